//! Matrix products: `matmul` (matrix-matrix, matrix-vector, vector-matrix, vector-vector
//! as in NumPy, without batching), `dot` (inner product of two vectors of equal length)
//! and `outer` (a b^T of two vectors).
//!
//! C = A B: vjp gA = G B^T, gB = A^T G; jvp dC = dA B + A dB. Vectors are treated as a
//! single row (left operand) or a single column (right operand) and the unit axis is
//! dropped from the result. Large products go through `faer`'s GEMM (sequential, so the
//! result does not depend on the thread count); small ones use a plain loop.

use crate::error::{GraphError, Location, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::registry::{Arity, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use faer::{Accum, MatMut, MatRef, Par};
use smallvec::smallvec;
use std::sync::Arc;

/// `out (m x n) (+)= op(a) op(b)` with row-major storage; `ta` means `a` is stored as
/// k x m and used transposed, `tb` that `b` is stored n x k.
pub(crate) fn gemm(
    a: &[f64],
    ta: bool,
    b: &[f64],
    tb: bool,
    out: &mut [f64],
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
) {
    if m * n * k >= 32 * 32 * 32 {
        let a = if ta {
            MatRef::from_row_major_slice(a, k, m).transpose()
        } else {
            MatRef::from_row_major_slice(a, m, k)
        };
        let b = if tb {
            MatRef::from_row_major_slice(b, n, k).transpose()
        } else {
            MatRef::from_row_major_slice(b, k, n)
        };
        let dst = MatMut::from_row_major_slice_mut(out, m, n);
        let acc = if accumulate {
            Accum::Add
        } else {
            Accum::Replace
        };
        faer::linalg::matmul::matmul(dst, acc, a, b, 1.0, Par::Seq);
        return;
    }
    if n == 1 && !ta {
        // Matrix-vector: one contiguous dot product per row.
        for (i, o) in out.iter_mut().enumerate().take(m) {
            let row = &a[i * k..(i + 1) * k];
            let d: f64 = row.iter().zip(b).map(|(x, y)| x * y).sum();
            *o = if accumulate { *o + d } else { d };
        }
        return;
    }
    if !accumulate {
        out.fill(0.0);
    }
    if n == 1 && ta {
        // Transposed matrix-vector: axpy over the contiguous rows of the stored matrix.
        for p in 0..k {
            let bp = b[p];
            for (o, &x) in out[..m].iter_mut().zip(&a[p * m..(p + 1) * m]) {
                *o += x * bp;
            }
        }
        return;
    }
    // out[i, :] += a(i, p) * b(p, :), with the loop order that reads `a` contiguously.
    let mut axpy = |i: usize, p: usize, aip: f64| {
        let row = &mut out[i * n..(i + 1) * n];
        if tb {
            for (j, o) in row.iter_mut().enumerate() {
                *o += aip * b[j * k + p];
            }
        } else {
            for (o, &bv) in row.iter_mut().zip(&b[p * n..(p + 1) * n]) {
                *o += aip * bv;
            }
        }
    };
    if ta {
        for p in 0..k {
            for i in 0..m {
                axpy(i, p, a[p * m + i]);
            }
        }
    } else {
        for i in 0..m {
            for p in 0..k {
                axpy(i, p, a[i * k + p]);
            }
        }
    }
}

/// Matrix product with NumPy rank-1/rank-2 rules.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Matmul;

/// (m, k, n) of `a @ b` and the output shape.
fn dims(a: &Shape, b: &Shape) -> Result<(usize, usize, usize, Shape), OpError> {
    let (m, ka, av) = match a.dims() {
        [k] => (1, *k, true),
        [m, k] => (*m, *k, false),
        _ => {
            return Err(OpError::shape(
                "matmul",
                &[a, b],
                "operands must have rank 1 or 2",
            ));
        }
    };
    let (kb, n, bv) = match b.dims() {
        [k] => (*k, 1, true),
        [k, n] => (*k, *n, false),
        _ => {
            return Err(OpError::shape(
                "matmul",
                &[a, b],
                "operands must have rank 1 or 2",
            ));
        }
    };
    if ka != kb {
        return Err(OpError::shape(
            "matmul",
            &[a, b],
            format!("inner dimensions differ ({ka} vs {kb})"),
        ));
    }
    let out = match (av, bv) {
        (true, true) => Shape::scalar(),
        (true, false) => Shape::new(&[n]),
        (false, true) => Shape::new(&[m]),
        (false, false) => Shape::new(&[m, n]),
    };
    Ok((m, ka, n, out))
}

impl Operator for Matmul {
    fn name(&self) -> &str {
        "matmul"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("matmul", inputs, 2)?;
        Ok(vec![dims(inputs[0], inputs[1])?.3])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let (m, k, n, _) = dims(inputs[0].shape(), inputs[1].shape())?;
        gemm(
            inputs[0].data(),
            false,
            inputs[1].data(),
            false,
            outputs[0].data_mut(),
            m,
            k,
            n,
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
        let (sa, sb) = (args.input_shape(0), args.input_shape(1));
        let (m, k, n, _) = dims(sa, sb)?;
        let g = cot[0].data();
        let ga = if wanted[0] {
            // gA (m x k) = G (m x n) B^T
            let mut t = args.uninit(sa);
            gemm(
                g,
                false,
                args.input(1)?.data(),
                true,
                t.data_mut(),
                m,
                n,
                k,
                false,
            );
            Some(t)
        } else {
            None
        };
        let gb = if wanted[1] {
            // gB (k x n) = A^T G
            let mut t = args.uninit(sb);
            gemm(
                args.input(0)?.data(),
                true,
                g,
                false,
                t.data_mut(),
                k,
                m,
                n,
                false,
            );
            Some(t)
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
        let (m, k, n, so) = dims(args.input_shape(0), args.input_shape(1))?;
        let mut t = args.zeros(&so);
        let out = t.data_mut();
        if let Some(ta) = tan[0] {
            gemm(
                ta.data(),
                false,
                args.input(1)?.data(),
                false,
                out,
                m,
                k,
                n,
                true,
            );
        }
        if let Some(tb) = tan[1] {
            gemm(
                args.input(0)?.data(),
                false,
                tb.data(),
                false,
                out,
                m,
                k,
                n,
                true,
            );
        }
        Ok(smallvec![t])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some("matmul".into())
    }
}

/// `matmul(a, b) + c` as one instruction: the compiler's form of a product whose only
/// reader adds a one-element value or a value of the product's shape to it (an affine
/// map `A x + b`), so that a chain of such maps is half as many instructions. The
/// values are the two operators' (the product, then the sum in the same rounding); the
/// derivatives are theirs: gA = G B^T, gB = A^T G, gc = G (or, for one element, the sum
/// of G in order, as `add`'s broadcast rule adds it).
///
/// With `--trace-nan` ([`crate::eval::tracing`]) a non-finite value is reported as the
/// product's or the sum's, at its source location (`members`).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct MatmulAdd {
    /// The two operators it stands for, `[product, sum]`: name and source location.
    pub members: [(String, Location); 2],
}

impl MatmulAdd {
    /// The error of a non-finite element of member `m`'s value, if there is one.
    fn check(&self, m: usize, v: &[f64]) -> Result<(), OpError> {
        match crate::eval::first_nonfinite(v) {
            Some((index, value)) => Err(OpError::NonFinite {
                op: self.members[m].0.clone(),
                location: self.members[m].1.clone(),
                index,
                value,
            }),
            None => Ok(()),
        }
    }

    /// Adds `c` (one element, or one per output element) to the product in `out`.
    fn add_c(c: &[f64], out: &mut [f64]) {
        if let [c] = c {
            out.iter_mut().for_each(|o| *o += c);
        } else {
            out.iter_mut().zip(c).for_each(|(o, &c)| *o += c);
        }
    }
}

impl Operator for MatmulAdd {
    fn name(&self) -> &str {
        "matmul_add"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("matmul_add", inputs, 3)?;
        let so = dims(inputs[0], inputs[1])?.3;
        if inputs[2].numel() != 1 && inputs[2] != &so {
            return Err(OpError::shape(
                "matmul_add",
                inputs,
                "the added value must have one element or the product's shape",
            ));
        }
        Ok(vec![so])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        Matmul.forward(&inputs[..2], outputs, save)?;
        let trace = crate::eval::tracing();
        if trace {
            self.check(0, outputs[0].data())?;
        }
        Self::add_c(inputs[2].data(), outputs[0].data_mut());
        if trace {
            self.check(1, outputs[0].data())?;
        }
        Ok(None)
    }

    fn uses(&self, wanted: &[bool]) -> Uses {
        // The product's partners; `c` is never read.
        Uses::partners(&wanted[..2])
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let gc = if wanted[2] {
            let g = cot[0].data();
            let sc = args.input_shape(2);
            Some(if sc.numel() == 1 {
                let v = g.iter().fold(0.0, |acc, &v| acc + v);
                Tensor::new(sc.clone(), vec![v])?
            } else {
                args.copy(&cot[0])
            })
        } else {
            None
        };
        let mut g = Matmul.vjp(args, cot, &wanted[..2])?;
        g.push(gc);
        Ok(g)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let mut t = Matmul.jvp(args, &tan[..2])?;
        if let Some(tc) = tan[2] {
            Self::add_c(tc.data(), t[0].data_mut());
        }
        Ok(t)
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

/// Inner product of two vectors of equal length.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Dot;

impl Operator for Dot {
    fn name(&self) -> &str {
        "dot"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("dot", inputs, 2)?;
        match (inputs[0].dims(), inputs[1].dims()) {
            ([a], [b]) if a == b => Ok(vec![Shape::scalar()]),
            _ => Err(OpError::shape(
                "dot",
                inputs,
                "operands must be vectors of equal length",
            )),
        }
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        outputs[0].data_mut()[0] = inputs[0].dot(inputs[1]);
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
        let g = cot[0].data()[0];
        let side = |i: usize| -> Result<Option<Tensor>, OpError> {
            if !wanted[i] {
                return Ok(None);
            }
            let mut t = args.input(1 - i)?.clone();
            t.scale(g);
            Ok(Some(t))
        };
        Ok(smallvec![side(0)?, side(1)?])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let mut v = 0.0;
        if let Some(t) = tan[0] {
            v += t.dot(args.input(1)?);
        }
        if let Some(t) = tan[1] {
            v += t.dot(args.input(0)?);
        }
        Ok(smallvec![Tensor::scalar(v)])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some("dot".into())
    }
}

/// Outer product y_ij = a_i b_j of two vectors.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Outer;

impl Operator for Outer {
    fn name(&self) -> &str {
        "outer"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("outer", inputs, 2)?;
        match (inputs[0].dims(), inputs[1].dims()) {
            ([m], [n]) => Ok(vec![Shape::new(&[*m, *n])]),
            _ => Err(OpError::shape("outer", inputs, "operands must be vectors")),
        }
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let (m, n) = (inputs[0].numel(), inputs[1].numel());
        gemm(
            inputs[0].data(),
            false,
            inputs[1].data(),
            false,
            outputs[0].data_mut(),
            m,
            1,
            n,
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
        let (m, n) = (args.input_shape(0).numel(), args.input_shape(1).numel());
        let g = cot[0].data();
        let ga = if wanted[0] {
            let mut d = vec![0.0; m];
            gemm(
                g,
                false,
                args.input(1)?.data(),
                false,
                &mut d,
                m,
                n,
                1,
                false,
            );
            Some(Tensor::vector(&d))
        } else {
            None
        };
        let gb = if wanted[1] {
            let mut d = vec![0.0; n];
            gemm(
                args.input(0)?.data(),
                false,
                g,
                false,
                &mut d,
                1,
                m,
                n,
                false,
            );
            Some(Tensor::vector(&d))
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
        let (m, n) = (args.input_shape(0).numel(), args.input_shape(1).numel());
        let mut out = vec![0.0; m * n];
        if let Some(t) = tan[0] {
            gemm(
                t.data(),
                false,
                args.input(1)?.data(),
                false,
                &mut out,
                m,
                1,
                n,
                true,
            );
        }
        if let Some(t) = tan[1] {
            gemm(
                args.input(0)?.data(),
                false,
                t.data(),
                false,
                &mut out,
                m,
                1,
                n,
                true,
            );
        }
        Ok(smallvec![Tensor::new([m, n], out)?])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some("outer".into())
    }
}

pub(crate) fn register(r: &mut Registry) {
    let ab = || Arity::Fixed(vec!["a", "b"]);
    r.register(OpInfo::new(
        "matmul",
        "matrix product a @ b (rank 1 or 2 operands)",
        ab(),
        vec![],
        |_| Ok(Arc::new(Matmul) as Arc<dyn Operator>),
    ))
    .expect("unique");
    r.register(OpInfo::new(
        "dot",
        "inner product of two vectors",
        ab(),
        vec![],
        |_| Ok(Arc::new(Dot) as Arc<dyn Operator>),
    ))
    .expect("unique");
    r.register(OpInfo::new(
        "outer",
        "outer product a b^T of two vectors",
        ab(),
        vec![],
        |_| Ok(Arc::new(Outer) as Arc<dyn Operator>),
    ))
    .expect("unique");
}

impl Graph {
    /// Matrix product `a @ b`.
    pub fn matmul(&mut self, a: Value, b: Value) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Matmul), &[a, b])
    }

    /// Inner product of two vectors.
    pub fn dot(&mut self, a: Value, b: Value) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Dot), &[a, b])
    }

    /// Outer product of two vectors.
    pub fn outer(&mut self, a: Value, b: Value) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Outer), &[a, b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;

    #[test]
    fn products_pass_the_derivative_check() {
        let mut rng = Rng::new(4);
        let cases: [(&[usize], &[usize]); 5] = [
            (&[3, 4], &[4, 2]),
            (&[3, 4], &[4]),
            (&[4], &[4, 2]),
            (&[4], &[4]),
            (&[40, 35], &[35, 33]),
        ];
        for (sa, sb) in cases {
            let (a, b) = (rng.tensor(sa, -1.0, 1.0), rng.tensor(sb, -1.0, 1.0));
            check_op(Arc::new(Matmul), &[a, b], &format!("matmul {sa:?} {sb:?}"));
        }
        check_op(
            Arc::new(Dot),
            &[rng.tensor([5], -1.0, 1.0), rng.tensor([5], -1.0, 1.0)],
            "dot",
        );
        check_op(
            Arc::new(Outer),
            &[rng.tensor([3], -1.0, 1.0), rng.tensor([4], -1.0, 1.0)],
            "outer",
        );
    }

    #[test]
    fn a_product_plus_a_value_passes_the_derivative_check() {
        // FD tolerance 1e-6, forward/reverse and dot-product agreement 1e-12 (`check_op`).
        let mut rng = Rng::new(6);
        let cases: [(&[usize], &[usize], &[usize]); 6] = [
            (&[3, 4], &[4], &[]),
            (&[3, 4], &[4], &[3]),
            (&[3, 4], &[4, 2], &[3, 2]),
            (&[3, 4], &[4, 2], &[1]),
            (&[4], &[4, 2], &[2]),
            (&[40, 35], &[35, 33], &[40, 33]),
        ];
        for (sa, sb, sc) in cases {
            let (a, b, c) = (
                rng.tensor(sa, -1.0, 1.0),
                rng.tensor(sb, -1.0, 1.0),
                rng.tensor(sc, -1.0, 1.0),
            );
            check_op(
                Arc::new(MatmulAdd::default()),
                &[a, b, c],
                &format!("matmul_add {sa:?} {sb:?} {sc:?}"),
            );
        }
        // The added value must have one element or the product's shape.
        let e = MatmulAdd::default()
            .output_shapes(&[
                &Shape::new(&[3, 4]),
                &Shape::new(&[4, 2]),
                &Shape::new(&[2]),
            ])
            .unwrap_err();
        assert!(
            e.to_string().contains("one element or the product's shape"),
            "{e}"
        );
    }

    #[test]
    fn large_and_small_kernels_agree() {
        let mut rng = Rng::new(5);
        let (m, k, n) = (40, 50, 45);
        let a = rng.tensor([m, k], -1.0, 1.0);
        let b = rng.tensor([k, n], -1.0, 1.0);
        let mut big = vec![0.0; m * n];
        gemm(a.data(), false, b.data(), false, &mut big, m, k, n, false);
        for i in 0..m {
            for j in 0..n {
                let s: f64 = (0..k)
                    .map(|p| a.data()[i * k + p] * b.data()[p * n + j])
                    .sum();
                assert!((s - big[i * n + j]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn mismatched_inner_dimensions_are_reported() {
        let e = Matmul
            .output_shapes(&[&Shape::new(&[3, 4]), &Shape::new(&[5, 2])])
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "matmul: incompatible shapes [3, 4] and [5, 2]: inner dimensions differ (4 vs 5)"
        );
    }
}
