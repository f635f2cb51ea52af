//! Dense linear solve `x = A^{-1} b` for a square A (n x n) and b of shape `[n]` or `[n, k]`,
//! by LU with partial pivoting (`faer`). A pivot not larger than n·eps times the largest
//! (or a NaN or infinite pivot) is reported as a singular matrix (an error naming the
//! operator), never a panic.
//!
//! Adjoint (one transposed solve with the saved factorization):
//! gb = A^{-T} g, gA = -gb x^T. Forward mode: dx = A^{-1} (db - dA x).

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::ops::matmul::gemm;
use crate::registry::{Arity, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use faer::linalg::solvers::{PartialPivLu, Solve};
use faer::{Mat, MatRef};
use smallvec::smallvec;
use std::sync::Arc;

/// Solves A x = b.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct LinearSolve;

fn factor(a: &Tensor) -> Result<PartialPivLu<f64>, OpError> {
    factor_rows("solve", a.data(), a.dims()[0])
}

/// LU of the row-major n x n matrix `a`, or a "singular matrix" error naming `op`.
pub(crate) fn factor_rows(op: &str, a: &[f64], n: usize) -> Result<PartialPivLu<f64>, OpError> {
    let lu = PartialPivLu::new(MatRef::from_row_major_slice(a, n, n));
    let u = lu.U();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for i in 0..n {
        let p = u[(i, i)].abs();
        lo = lo.min(p);
        hi = hi.max(p);
    }
    // NaN pivots fail the comparison too.
    let well_posed = lo > f64::EPSILON * n as f64 * hi && hi.is_finite();
    if n > 0 && !well_posed {
        return Err(OpError::numerical(
            op,
            format!(
                "the {n}x{n} matrix is singular to working precision (smallest/largest pivot {:.3e})",
                lo / hi
            ),
        ));
    }
    Ok(lu)
}

/// Solves in place; `rhs` is row-major n x k. With `transpose`, solves A^T y = rhs.
pub(crate) fn solve_rows(
    lu: &PartialPivLu<f64>,
    rhs: &mut [f64],
    n: usize,
    k: usize,
    transpose: bool,
) {
    let mut m = Mat::from_fn(n, k, |i, j| rhs[i * k + j]);
    if transpose {
        lu.solve_transpose_in_place(m.as_mut());
    } else {
        lu.solve_in_place(m.as_mut());
    }
    for i in 0..n {
        for j in 0..k {
            rhs[i * k + j] = m[(i, j)];
        }
    }
}

fn cols(b: &Shape) -> usize {
    if b.rank() == 1 { 1 } else { b.dim(1) }
}

impl Operator for LinearSolve {
    fn name(&self) -> &str {
        "solve"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("solve", inputs, 2)?;
        let (a, b) = (inputs[0], inputs[1]);
        match (a.dims(), b.dims()) {
            ([n, m], [r]) | ([n, m], [r, _]) if n == m && m == r => Ok(vec![b.clone()]),
            ([n, m], _) if n == m => Err(OpError::shape(
                "solve",
                inputs,
                format!("b must have shape [{n}] or [{n}, k]"),
            )),
            _ => Err(OpError::shape("solve", inputs, "A must be a square matrix")),
        }
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let n = inputs[0].dims()[0];
        let k = cols(inputs[1].shape());
        let lu = factor(inputs[0])?;
        let x = outputs[0].data_mut();
        x.copy_from_slice(inputs[1].data());
        solve_rows(&lu, x, n, k, false);
        Ok(save.then(|| Box::new(lu) as Box<dyn std::any::Any + Send + Sync>))
    }

    fn uses(&self, wanted: &[bool]) -> Uses {
        // The factorization is saved state; x is read only for the derivative in A.
        Uses {
            inputs: crate::operator::InputUse::None,
            outputs: wanted[0],
        }
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let lu = args.saved::<PartialPivLu<f64>>()?;
        let sb = args.input_shape(1);
        let n = sb.dim(0);
        let k = cols(sb);
        let mut gb = cot[0].data().to_vec();
        solve_rows(lu, &mut gb, n, k, true);
        let ga = if wanted[0] {
            // gA = -gb x^T  (n x k times k x n)
            let x = args.output(0)?.data();
            let mut d = vec![0.0; n * n];
            gemm(&gb, false, x, true, &mut d, n, k, n, false);
            d.iter_mut().for_each(|v| *v = -*v);
            Some(Tensor::new([n, n], d)?)
        } else {
            None
        };
        let gb = if wanted[1] {
            Some(Tensor::new(sb.clone(), gb)?)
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
        let lu = args.saved::<PartialPivLu<f64>>()?;
        let sb = args.input_shape(1);
        let n = sb.dim(0);
        let k = cols(sb);
        let mut r = match tan[1] {
            Some(t) => t.data().to_vec(),
            None => vec![0.0; n * k],
        };
        if let Some(ta) = tan[0] {
            let x = args.output(0)?.data();
            let mut dax = vec![0.0; n * k];
            gemm(ta.data(), false, x, false, &mut dax, n, n, k, false);
            r.iter_mut().zip(&dax).for_each(|(r, d)| *r -= d);
        }
        solve_rows(lu, &mut r, n, k, false);
        Ok(smallvec![Tensor::new(sb.clone(), r)?])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some("solve".into())
    }
}

pub(crate) fn register(r: &mut Registry) {
    r.register(OpInfo::new(
        "solve",
        "dense linear solve x = A^{-1} b (LU with partial pivoting)",
        Arity::Fixed(vec!["A", "b"]),
        vec![],
        |_| Ok(Arc::new(LinearSolve) as Arc<dyn Operator>),
    ))
    .expect("unique");
}

impl Graph {
    /// Solves `a x = b` for x.
    pub fn solve(&mut self, a: Value, b: Value) -> Result<Value, GraphError> {
        self.apply1(Arc::new(LinearSolve), &[a, b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;

    fn well_conditioned(rng: &mut Rng, n: usize) -> Tensor {
        let mut a = rng.tensor([n, n], -1.0, 1.0);
        for i in 0..n {
            a.data_mut()[i * n + i] += n as f64;
        }
        a
    }

    #[test]
    fn solves_a_known_system() {
        let a = Tensor::matrix(&[&[4.0, 1.0], &[2.0, 3.0]]).unwrap();
        let b = Tensor::vector(&[1.0, 2.0]);
        let mut out = vec![Tensor::zeros([2])];
        LinearSolve.forward(&[&a, &b], &mut out, false).unwrap();
        // x = [1/10, 3/5]
        assert!((out[0].data()[0] - 0.1).abs() < 1e-15);
        assert!((out[0].data()[1] - 0.6).abs() < 1e-15);
    }

    #[test]
    fn solve_passes_the_derivative_check() {
        let mut rng = Rng::new(6);
        for n in [1, 3, 6] {
            let a = well_conditioned(&mut rng, n);
            check_op(
                Arc::new(LinearSolve),
                &[a.clone(), rng.tensor([n], -1.0, 1.0)],
                "solve vector",
            );
            check_op(
                Arc::new(LinearSolve),
                &[a, rng.tensor([n, 2], -1.0, 1.0)],
                "solve matrix",
            );
        }
    }

    #[test]
    fn singular_matrices_and_bad_shapes_are_errors() {
        let a = Tensor::matrix(&[&[1.0, 2.0], &[2.0, 4.0]]).unwrap();
        let b = Tensor::vector(&[1.0, 2.0]);
        let mut out = vec![Tensor::zeros([2])];
        let e = LinearSolve.forward(&[&a, &b], &mut out, false).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("solve: the 2x2 matrix is singular"),
            "{e}"
        );
        let e = LinearSolve
            .output_shapes(&[&Shape::new(&[2, 3]), &Shape::new(&[2])])
            .unwrap_err();
        assert!(e.to_string().contains("square"), "{e}");
        let e = LinearSolve
            .output_shapes(&[&Shape::new(&[2, 2]), &Shape::new(&[3])])
            .unwrap_err();
        assert!(e.to_string().contains("b must have shape [2]"), "{e}");
    }
}
