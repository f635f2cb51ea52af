//! Selection along one axis: `slice` (a Python slice `start:stop:step` of one axis) and
//! `index` (one position of one axis, which is removed).
//!
//! Both view the input of shape `[outer..., n, inner...]` as `x[o, p, i]` and pick the
//! positions `p_0, ..., p_{m-1}` of the axis:
//! - slice: `p_j = start + j step` for `j < m`, with `start` and `stop` negative from the
//!   end and clamped exactly as Python clamps explicit integers (so `stop = i64::MAX` runs to
//!   the end for a positive step; a full reversal is `start = -1, stop = i64::MIN,
//!   step = -1`); the output keeps the axis with length `m`;
//! - index: `m = 1`, `p_0 = index` (negative from the end); the axis is removed.
//!
//! Forward `y[o, j, i] = x[o, p_j, i]`. Both are linear, so
//! jvp `ẏ[o, j, i] = ẋ[o, p_j, i]` and vjp scatters the cotangent into zeros:
//! `x̄[o, p_j, i] = ȳ[o, j, i]` (zero at positions not picked).
//!
//! The axis kernels here (`split_axis`, `take`, `put_add`) are shared with `gather` and
//! `scatter`; `cumsum` uses `split_axis`.

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::registry::{Arity, Attr, AttrKind, AttrSpec, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// `(outer, n, inner)` of `dims` around `axis`: the element counts before the axis, of the
/// axis, and after it.
pub(crate) fn split_axis(dims: &[usize], axis: usize) -> (usize, usize, usize) {
    let outer = dims[..axis].iter().product();
    let inner = dims[axis + 1..].iter().product();
    (outer, dims[axis], inner)
}

/// `out[o, j, i] = x[o, pos[j], i]` with `x` of shape `[outer, n, inner]` and `out` of
/// shape `[outer, pos.len(), inner]`. Every position must be below `n`.
pub(crate) fn take(
    x: &[f64],
    out: &mut [f64],
    outer: usize,
    n: usize,
    inner: usize,
    pos: &[usize],
) {
    let m = pos.len();
    if inner == 1 {
        for o in 0..outer {
            let (src, dst) = (&x[o * n..(o + 1) * n], &mut out[o * m..(o + 1) * m]);
            for (d, &p) in dst.iter_mut().zip(pos) {
                *d = src[p];
            }
        }
        return;
    }
    for o in 0..outer {
        for (j, &p) in pos.iter().enumerate() {
            let s = (o * n + p) * inner;
            let d = (o * m + j) * inner;
            out[d..d + inner].copy_from_slice(&x[s..s + inner]);
        }
    }
}

/// `out[o, pos[j], i] += x[o, j, i]` with `x` of shape `[outer, pos.len(), inner]` and
/// `out` of shape `[outer, n, inner]` (repeated positions accumulate).
pub(crate) fn put_add(
    x: &[f64],
    out: &mut [f64],
    outer: usize,
    n: usize,
    inner: usize,
    pos: &[usize],
) {
    let m = pos.len();
    for o in 0..outer {
        for (j, &p) in pos.iter().enumerate() {
            let s = (o * m + j) * inner;
            let d = (o * n + p) * inner;
            for (a, &b) in out[d..d + inner].iter_mut().zip(&x[s..s + inner]) {
                *a += b;
            }
        }
    }
}

/// Which positions of the axis are selected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Selection {
    /// The Python slice `start:stop:step` (the axis is kept).
    Range {
        /// First position (negative counts from the end).
        start: i64,
        /// End, exclusive (negative counts from the end; `i64::MAX` is the end).
        stop: i64,
        /// Stride, nonzero (negative walks backwards).
        step: i64,
    },
    /// One position (negative counts from the end); the axis is removed.
    Index(i64),
}

/// The first position and the length of the Python slice `start:stop:step` of an axis of
/// length `n` (CPython's `PySlice_AdjustIndices`; `(0, 0)` when empty). `step` must be
/// nonzero.
pub fn slice_range(n: usize, start: i64, stop: i64, step: i64) -> (usize, usize) {
    let n = n as i64;
    let clamp = |v: i64| {
        if v < 0 {
            let v = v.saturating_add(n);
            if v < 0 {
                if step < 0 { -1 } else { 0 }
            } else {
                v
            }
        } else if v >= n {
            if step < 0 { n - 1 } else { n }
        } else {
            v
        }
    };
    // i128: `-step` and the products below cannot overflow.
    let (start, stop, step) = (clamp(start) as i128, clamp(stop) as i128, step as i128);
    let len = if step < 0 {
        if stop < start {
            (start - stop - 1) / -step + 1
        } else {
            0
        }
    } else if start < stop {
        (stop - start - 1) / step + 1
    } else {
        0
    };
    if len == 0 {
        (0, 0)
    } else {
        (start as usize, len as usize)
    }
}

/// The positions `start, start + step, ...` of the Python slice `start:stop:step` of an axis
/// of length `n` (CPython's `PySlice_AdjustIndices`). `step` must be nonzero.
pub fn slice_positions(n: usize, start: i64, stop: i64, step: i64) -> Vec<usize> {
    let (first, len) = slice_range(n, start, stop, step);
    (0..len)
        .map(|j| (first as i128 + j as i128 * step as i128) as usize)
        .collect()
}

/// The selection of one axis of an input shape: where, which positions (the arithmetic
/// progression `first + j step`, `j < len`: no position vector is built per call), and the
/// result.
struct Plan {
    outer: usize,
    n: usize,
    inner: usize,
    first: usize,
    step: isize,
    len: usize,
    out: Shape,
}

impl Plan {
    /// Position `j` of the selection.
    fn at(&self, j: usize) -> usize {
        (self.first as isize + j as isize * self.step) as usize
    }

    /// `out[o, j, i] = x[o, p_j, i]`. A unit step copies one contiguous run of
    /// `len · inner` numbers per outer index (a `memcpy`).
    fn take(&self, x: &[f64], out: &mut [f64]) {
        let (n, m, inner) = (self.n, self.len, self.inner);
        if m == 0 || inner == 0 {
            return;
        }
        if self.step == 1 {
            let run = m * inner;
            for o in 0..self.outer {
                let s = (o * n + self.first) * inner;
                out[o * run..(o + 1) * run].copy_from_slice(&x[s..s + run]);
            }
            return;
        }
        for o in 0..self.outer {
            for j in 0..m {
                let s = (o * n + self.at(j)) * inner;
                let d = (o * m + j) * inner;
                out[d..d + inner].copy_from_slice(&x[s..s + inner]);
            }
        }
    }

    /// The cotangent of the input: `x̄[o, p_j, i] = ȳ[o, j, i]`, zero elsewhere (the
    /// positions are distinct, so every element is written once, and only the elements
    /// not selected are zeroed).
    fn scatter(&self, y: &[f64], g: &mut [f64]) {
        let (n, m, inner) = (self.n, self.len, self.inner);
        if self.step == 1 {
            let run = m * inner;
            for o in 0..self.outer {
                let base = o * n * inner;
                let s = base + self.first * inner;
                g[base..s].fill(0.0);
                g[s..s + run].copy_from_slice(&y[o * run..(o + 1) * run]);
                g[s + run..base + n * inner].fill(0.0);
            }
            return;
        }
        g.fill(0.0);
        for o in 0..self.outer {
            for j in 0..m {
                let d = (o * n + self.at(j)) * inner;
                let s = (o * m + j) * inner;
                g[d..d + inner].copy_from_slice(&y[s..s + inner]);
            }
        }
    }
}

/// `slice` or `index` of one axis.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Slice {
    axis: i64,
    sel: Selection,
}

impl Slice {
    /// The slice `start:stop:step` of `axis` (validated when applied: `step` must be
    /// nonzero).
    pub fn range(axis: i64, start: i64, stop: i64, step: i64) -> Self {
        Slice {
            axis,
            sel: Selection::Range { start, stop, step },
        }
    }

    /// Position `index` of `axis`, removing the axis.
    pub fn index(axis: i64, index: i64) -> Self {
        Slice {
            axis,
            sel: Selection::Index(index),
        }
    }

    /// Checks the configuration alone (the shape checks are in `output_shapes`).
    fn validate(&self) -> Result<(), OpError> {
        match self.sel {
            Selection::Range { step: 0, .. } => {
                Err(OpError::invalid(self.name(), "step must be nonzero"))
            }
            _ => Ok(()),
        }
    }

    fn plan(&self, s: &Shape) -> Result<Plan, OpError> {
        self.validate()?;
        let name = self.name();
        let axis = s.axis(self.axis).ok_or_else(|| {
            OpError::shape(
                name,
                &[s],
                format!("axis {} is out of range for rank {}", self.axis, s.rank()),
            )
        })?;
        let (outer, n, inner) = split_axis(s.dims(), axis);
        let mut dims = s.dims().to_vec();
        let (first, step, len) = match self.sel {
            Selection::Range { start, stop, step } => {
                let (first, len) = slice_range(n, start, stop, step);
                dims[axis] = len;
                (first, step as isize, len)
            }
            Selection::Index(i) => {
                let p = if i < 0 { i + n as i64 } else { i };
                if !(0..n as i64).contains(&p) {
                    return Err(OpError::shape(
                        name,
                        &[s],
                        format!("index {i} is out of range for axis {axis} of length {n}"),
                    ));
                }
                dims.remove(axis);
                (p as usize, 1, 1)
            }
        };
        Ok(Plan {
            outer,
            n,
            inner,
            first,
            step,
            len,
            out: Shape::from(dims),
        })
    }
}

impl Operator for Slice {
    fn name(&self) -> &str {
        match self.sel {
            Selection::Range { .. } => "slice",
            Selection::Index(_) => "index",
        }
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(self.name(), inputs, 1)?;
        Ok(vec![self.plan(inputs[0])?.out])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let p = self.plan(inputs[0].shape())?;
        p.take(inputs[0].data(), outputs[0].data_mut());
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn flat_view(&self, input: &Shape) -> Option<usize> {
        let p = self.plan(input).ok()?;
        // One run of `len` positions per outer index, and the runs adjacent: a unit step
        // (or a single position) over the whole tensor (one outer index) or the full axis.
        let unit = p.step == 1 || p.len <= 1;
        (unit && (p.outer == 1 || (p.first == 0 && p.len == p.n))).then_some(p.first * p.inner)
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
        // `scatter` writes every element (the selected ones and zeros elsewhere).
        let mut g = args.uninit(s);
        p.scatter(cot[0].data(), g.data_mut());
        Ok(smallvec![Some(g)])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let mut out = args.zeros(args.output_shape(0));
        if let Some(t) = tan[0] {
            let p = self.plan(args.input_shape(0))?;
            p.take(t.data(), out.data_mut());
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
        "slice",
        "the Python slice start:stop:step of one axis",
        Arity::Fixed(vec!["x"]),
        vec![
            AttrSpec::optional("axis", AttrKind::Int, Attr::Int(0)),
            AttrSpec::optional("start", AttrKind::Int, Attr::Int(0)),
            AttrSpec::optional("stop", AttrKind::Int, Attr::Int(i64::MAX)),
            AttrSpec::optional("step", AttrKind::Int, Attr::Int(1)),
        ],
        |a| {
            let op = Slice::range(
                a.int("slice", "axis")?,
                a.int("slice", "start")?,
                a.int("slice", "stop")?,
                a.int("slice", "step")?,
            );
            op.validate()?;
            Ok(Arc::new(op) as Arc<dyn Operator>)
        },
    ))
    .expect("primitive names are unique");
    r.register(OpInfo::new(
        "index",
        "one position of one axis, removing the axis",
        Arity::Fixed(vec!["x"]),
        vec![
            AttrSpec::optional("axis", AttrKind::Int, Attr::Int(0)),
            AttrSpec::required("index", AttrKind::Int),
        ],
        |a| {
            let op = Slice::index(a.int("index", "axis")?, a.int("index", "index")?);
            Ok(Arc::new(op) as Arc<dyn Operator>)
        },
    ))
    .expect("primitive names are unique");
}

impl Graph {
    /// The Python slice `start:stop:step` of `axis` (negative `start` / `stop` count from
    /// the end and are clamped like Python's; `i64::MAX` as `stop` is the end).
    pub fn slice(
        &mut self,
        x: Value,
        axis: i64,
        start: i64,
        stop: i64,
        step: i64,
    ) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Slice::range(axis, start, stop, step)), &[x])
    }

    /// Position `i` of `axis` (negative counts from the end), with the axis removed.
    pub fn index(&mut self, x: Value, axis: i64, i: i64) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Slice::index(axis, i)), &[x])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;
    use crate::registry::Attrs;

    fn run(op: &Slice, x: &Tensor) -> Tensor {
        crate::ops::tests::forward(op, &[x])
    }

    #[test]
    fn positions_follow_python() {
        // Compared with CPython: list(range(5))[a:b:c].
        let p = |a, b, c| slice_positions(5, a, b, c);
        assert_eq!(p(0, i64::MAX, 1), vec![0, 1, 2, 3, 4]);
        assert_eq!(p(1, 4, 2), vec![1, 3]);
        assert_eq!(p(-2, i64::MAX, 1), vec![3, 4]);
        assert_eq!(p(-1, i64::MIN, -1), vec![4, 3, 2, 1, 0]);
        assert_eq!(p(4, 0, -2), vec![4, 2]);
        assert_eq!(p(10, -10, -3), vec![4, 1]);
        assert_eq!(p(-10, 10, 3), vec![0, 3]);
        assert_eq!(p(3, 1, 1), Vec::<usize>::new());
        assert_eq!(p(0, i64::MAX, -1), Vec::<usize>::new());
        assert_eq!(slice_positions(0, 0, i64::MAX, -1), Vec::<usize>::new());
        assert_eq!(p(i64::MAX, i64::MIN, i64::MIN), vec![4]);
        assert_eq!(p(i64::MIN, i64::MAX, i64::MAX), vec![0]);
    }

    #[test]
    fn closed_form_values() {
        let x = Tensor::from_fn([2, 4], |i| i as f64);
        let y = run(&Slice::range(1, -1, 0, -2), &x);
        assert_eq!(y.dims(), &[2, 2]);
        assert_eq!(y.data(), &[3.0, 1.0, 7.0, 5.0]);
        let y = run(&Slice::range(-2, 1, i64::MAX, 1), &x);
        assert_eq!(y.dims(), &[1, 4]);
        assert_eq!(y.data(), &[4.0, 5.0, 6.0, 7.0]);
        let y = run(&Slice::index(-1, -3), &x);
        assert_eq!(y.dims(), &[2]);
        assert_eq!(y.data(), &[1.0, 5.0]);
        let y = run(&Slice::index(0, 1), &x);
        assert_eq!(y.data(), &[4.0, 5.0, 6.0, 7.0]);
        // An index of a vector is a scalar.
        let y = run(&Slice::index(0, 2), &Tensor::vector(&[1.0, 2.0, 3.0]));
        assert!(y.shape().is_scalar());
        assert_eq!(y.item(), Some(3.0));
    }

    #[test]
    fn derivative_checks() {
        let mut rng = Rng::new(11);
        let cases: [(&[usize], Slice); 8] = [
            (&[5], Slice::range(0, 1, 4, 1)),
            (&[5], Slice::range(0, -1, i64::MIN, -2)),
            (&[3, 4], Slice::range(-1, 3, 0, -1)),
            (&[3, 4], Slice::range(0, 0, i64::MAX, 2)),
            (&[2, 3, 4], Slice::range(1, -2, i64::MAX, 1)),
            (&[2, 3, 4], Slice::index(-2, 1)),
            (&[2, 3, 4], Slice::index(0, -1)),
            (&[4], Slice::index(-1, -4)),
        ];
        for (shape, op) in cases {
            let x = rng.tensor(shape, -2.0, 2.0);
            let label = format!("{op:?} {shape:?}");
            check_op(Arc::new(op), &[x], &label);
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut g = Graph::new();
        let x = g.input("x", [2, 3]).unwrap();
        let e = g.index(x, 1, 3).unwrap_err().to_string();
        assert_eq!(
            e,
            "index: incompatible shapes [2, 3]: index 3 is out of range for axis 1 of length 3"
        );
        let e = g.index(x, 0, -3).unwrap_err().to_string();
        assert!(e.starts_with("index:") && e.contains("[2, 3]"), "{e}");
        let e = g.slice(x, 2, 0, 1, 1).unwrap_err().to_string();
        assert!(e.starts_with("slice:") && e.contains("axis 2"), "{e}");
        let e = g.slice(x, 0, 0, 1, 0).unwrap_err().to_string();
        assert_eq!(e, "slice: step must be nonzero");
        let s = g.scalar(1.0);
        assert!(g.index(s, 0, 0).is_err());

        let r = Registry::with_primitives();
        let e = r
            .build("slice", &Attrs::new().with("step", Attr::Int(0)))
            .unwrap_err();
        assert_eq!(e.to_string(), "slice: step must be nonzero");
        let e = r.build("index", &Attrs::new()).unwrap_err();
        assert!(e.to_string().starts_with("index: missing required"), "{e}");
        let op = r
            .build("slice", &Attrs::new().with("start", Attr::Int(-2)))
            .unwrap();
        assert_eq!(
            op.output_shapes(&[&Shape::new(&[5, 2])]).unwrap(),
            vec![Shape::new(&[2, 2])]
        );
    }
}
