//! Axis permutation `transpose(x; perm)`: output axis `i` is input axis `perm[i]`, i.e.
//! `y[j_0, ..., j_{r-1}] = x[k]` with `k[perm[i]] = j_i`. An empty `perm` reverses all
//! axes (the matrix transpose for rank 2); negative entries count from the end.
//!
//! Linear: jvp `ẏ = transpose(ẋ; perm)`, vjp `x̄ = transpose(ȳ; perm⁻¹)` with
//! `perm⁻¹[perm[i]] = i`.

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

/// `out = x` with its axes permuted: output axis `i` is axis `perm[i]` of `x` (shape `dims`).
fn permute(x: &[f64], dims: &[usize], perm: &[usize], out: &mut [f64]) {
    let r = dims.len();
    if out.is_empty() {
        return;
    }
    if perm.iter().enumerate().all(|(i, &p)| i == p) {
        out.copy_from_slice(x);
        return;
    }
    let st = Shape::new(dims).strides();
    let od: Vec<usize> = perm.iter().map(|&p| dims[p]).collect();
    // Input stride of each output axis.
    let os: Vec<usize> = perm.iter().map(|&p| st[p]).collect();
    let mut idx = vec![0usize; r];
    let last = r - 1;
    let (ld, ls) = (od[last], os[last]);
    let (mut off, mut i) = (0usize, 0usize);
    loop {
        for (j, o) in out[i..i + ld].iter_mut().enumerate() {
            *o = x[off + j * ls];
        }
        i += ld;
        // Advance the odometer over the leading output axes.
        let mut d = last;
        loop {
            if d == 0 {
                return;
            }
            d -= 1;
            idx[d] += 1;
            off += os[d];
            if idx[d] < od[d] {
                break;
            }
            off -= os[d] * idx[d];
            idx[d] = 0;
        }
    }
}

/// The axis permutation `transpose(x; perm)`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Transpose {
    perm: Vec<i64>,
}

impl Transpose {
    /// Output axis `i` is input axis `perm[i]` (negative from the end); empty reverses all
    /// axes. Validated against the input rank when applied.
    pub fn new(perm: &[i64]) -> Self {
        Transpose {
            perm: perm.to_vec(),
        }
    }

    /// The normalized permutation for an input of shape `s`.
    fn resolve(&self, s: &Shape) -> Result<Vec<usize>, OpError> {
        normalize(&self.perm, s.rank()).map_err(|why| OpError::shape("transpose", &[s], why))
    }
}

/// `perm` with negative entries resolved against rank `r` (empty: all axes reversed), or
/// why it is not a permutation of `0..r`.
fn normalize(perm: &[i64], r: usize) -> Result<Vec<usize>, String> {
    if perm.is_empty() {
        return Ok((0..r).rev().collect());
    }
    let bad = |why: String| format!("perm {perm:?} is not a permutation of 0..{r}: {why}");
    if perm.len() != r {
        return Err(bad(format!("it has {} entries", perm.len())));
    }
    let mut seen = vec![false; r];
    let mut p = Vec::with_capacity(r);
    for &a in perm {
        let i = if a < 0 { a + r as i64 } else { a };
        if !(0..r as i64).contains(&i) {
            return Err(bad(format!("axis {a} is out of range")));
        }
        if seen[i as usize] {
            return Err(bad(format!("axis {a} is repeated")));
        }
        seen[i as usize] = true;
        p.push(i as usize);
    }
    Ok(p)
}

impl Operator for Transpose {
    fn name(&self) -> &str {
        "transpose"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("transpose", inputs, 1)?;
        let s = inputs[0];
        let p = self.resolve(s)?;
        Ok(vec![Shape::from(
            p.iter().map(|&a| s.dim(a)).collect::<Vec<_>>(),
        )])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let x = inputs[0];
        let p = self.resolve(x.shape())?;
        permute(x.data(), x.dims(), &p, outputs[0].data_mut());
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
        let p = self.resolve(args.input_shape(0))?;
        let mut inv = vec![0; p.len()];
        for (i, &a) in p.iter().enumerate() {
            inv[a] = i;
        }
        let mut g = Tensor::zeros(args.input_shape(0).clone());
        permute(cot[0].data(), cot[0].dims(), &inv, g.data_mut());
        Ok(smallvec![Some(g)])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let mut out = Tensor::zeros(args.output_shape(0).clone());
        if let Some(t) = tan[0] {
            let p = self.resolve(args.input_shape(0))?;
            permute(t.data(), t.dims(), &p, out.data_mut());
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
        "transpose",
        "permutes the axes: output axis i is input axis perm[i] (empty perm reverses them)",
        Arity::Fixed(vec!["x"]),
        vec![AttrSpec::optional(
            "perm",
            AttrKind::Ints,
            Attr::Ints(vec![]),
        )],
        |a| {
            let perm = a.ints("transpose", "perm")?;
            // A nonempty perm fixes the rank, so it can be checked here already.
            normalize(&perm, perm.len()).map_err(|why| OpError::invalid("transpose", why))?;
            Ok(Arc::new(Transpose::new(&perm)) as Arc<dyn Operator>)
        },
    ))
    .expect("primitive names are unique");
}

impl Graph {
    /// Permutes the axes of `x`: output axis `i` is axis `perm[i]` of `x` (negative from
    /// the end); an empty `perm` reverses all axes.
    pub fn transpose(&mut self, x: Value, perm: &[i64]) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Transpose::new(perm)), &[x])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;
    use crate::registry::Attrs;

    fn run(perm: &[i64], x: &Tensor) -> Tensor {
        crate::ops::tests::forward(&Transpose::new(perm), &[x])
    }

    #[test]
    fn closed_form_values() {
        let x = Tensor::matrix(&[&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0]]).unwrap();
        let y = run(&[], &x);
        assert_eq!(y.dims(), &[3, 2]);
        assert_eq!(y.data(), &[1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
        assert_eq!(run(&[1, 0], &x), y);
        assert_eq!(run(&[-1, -2], &x), y);
        assert_eq!(run(&[0, 1], &x), x);
        // y[c, a, b] = x[a, b, c] for x[a, b, c] = 100a + 10b + c.
        let x = Tensor::from_fn([2, 3, 4], |i| {
            let (a, b, c) = (i / 12, (i / 4) % 3, i % 4);
            (100 * a + 10 * b + c) as f64
        });
        let y = run(&[2, 0, 1], &x);
        assert_eq!(y.dims(), &[4, 2, 3]);
        for c in 0..4 {
            for a in 0..2 {
                for b in 0..3 {
                    assert_eq!(y.data()[c * 6 + a * 3 + b], (100 * a + 10 * b + c) as f64);
                }
            }
        }
        let s = Tensor::scalar(3.5);
        assert_eq!(run(&[], &s), s);
    }

    #[test]
    fn derivative_checks() {
        let mut rng = Rng::new(13);
        let cases: [(&[usize], &[i64]); 6] = [
            (&[3], &[]),
            (&[2, 3], &[]),
            (&[2, 3], &[0, 1]),
            (&[2, 3, 4], &[2, 0, 1]),
            (&[2, 3, 4], &[-2, -1, 0]),
            (&[2, 1, 3, 2], &[3, 1, 0, 2]),
        ];
        for (shape, perm) in cases {
            let x = rng.tensor(shape, -2.0, 2.0);
            check_op(
                Arc::new(Transpose::new(perm)),
                &[x],
                &format!("transpose {shape:?} {perm:?}"),
            );
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut g = Graph::new();
        let x = g.input("x", [2, 3]).unwrap();
        let e = g.transpose(x, &[0, 0]).unwrap_err().to_string();
        assert_eq!(
            e,
            "transpose: incompatible shapes [2, 3]: perm [0, 0] is not a permutation of 0..2: \
             axis 0 is repeated"
        );
        let e = g.transpose(x, &[0, 1, 2]).unwrap_err().to_string();
        assert!(
            e.starts_with("transpose:") && e.contains("3 entries"),
            "{e}"
        );
        let e = g.transpose(x, &[0, 2]).unwrap_err().to_string();
        assert!(e.contains("axis 2 is out of range"), "{e}");

        let r = Registry::with_primitives();
        let e = r
            .build(
                "transpose",
                &Attrs::new().with("perm", Attr::Ints(vec![1, -1])),
            )
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "transpose: perm [1, -1] is not a permutation of 0..2: axis -1 is repeated"
        );
        assert!(
            r.build(
                "transpose",
                &Attrs::new().with("perm", Attr::Ints(vec![1, 0]))
            )
            .is_ok()
        );
    }
}
