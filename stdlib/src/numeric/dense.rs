//! Dense factorizations for the physics families: LU with partial pivoting ([`DenseLu`],
//! real or complex), Cholesky ([`DenseLlt`]) and the symmetric eigendecomposition
//! ([`symmetric_eigen`]), each taking its parallelism as an explicit [`Par`] argument.
//!
//! faer's high-level solvers (`PartialPivLu::new`, `Mat::llt`, `self_adjoint_eigen`)
//! follow faer's *global* parallelism setting, so a result's rounding (a blocked update
//! split by the number of threads) would depend on whoever set it last. Here the choice is
//! made by construction at the call site: [`Par::Seq`] everywhere in the standard library
//! today, which makes every result bit-identical for any rayon pool size (the robot's
//! evaluation and gradient are tested on 1 and 2 threads).
//!
//! **Singularity rule** (one rule for every dense LU): with `p_i` the magnitudes of the
//! pivots of `U`, the matrix is singular to working precision when
//! `min p_i <= 1e3 · n · ε · max p_i` (or a pivot is not finite), `ε` the machine epsilon
//! and `n` the order. The factor 1e3 leaves three digits of margin above the rounding of
//! the elimination itself (`n ε` relative); below it a solve would return digits that are
//! mostly rounding. A Cholesky factorization fails when a pivot is not positive.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::{factor as llt_factor, solve as llt_solve};
use faer::linalg::lu::partial_pivoting::{factor as lu_factor, solve as lu_solve};
use faer::perm::PermRef;
use faer::traits::ComplexField;
use faer::{Conj, Mat, MatMut, MatRef};

pub use faer::Par;

/// Why a factorization failed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FactorError {
    /// The LU pivots violate the singularity rule (see the module docs).
    #[error("the {n}x{n} matrix is singular to working precision (pivot ratio {ratio:.3e})")]
    Singular {
        /// The order of the matrix.
        n: usize,
        /// `min |p_i| / max |p_i|` over the pivots.
        ratio: f64,
    },
    /// A Cholesky pivot was not positive.
    #[error("the {n}x{n} matrix is not positive definite (pivot {index})")]
    NotPositiveDefinite {
        /// The order of the matrix.
        n: usize,
        /// The first failing pivot.
        index: usize,
    },
    /// The eigensolver did not converge.
    #[error("the {n}x{n} symmetric eigensolver did not converge")]
    NoConvergence {
        /// The order of the matrix.
        n: usize,
    },
}

/// The threshold of the singularity rule for order `n`: a pivot ratio at or below it is
/// singular.
pub fn singular_below(n: usize) -> f64 {
    1e3 * f64::EPSILON * n.max(1) as f64
}

/// A dense LU factorization with partial pivoting, `P A = L U`, stored packed.
#[derive(Clone, Debug)]
pub struct DenseLu<T: ComplexField> {
    lu: Mat<T>,
    fwd: Vec<usize>,
    bwd: Vec<usize>,
    par: Par,
}

impl<T: ComplexField<Real = f64>> DenseLu<T> {
    /// Factorizes the square matrix `a` and applies the singularity rule.
    pub fn factor(a: MatRef<'_, T>, par: Par) -> Result<Self, FactorError> {
        let n = a.nrows();
        assert_eq!(n, a.ncols(), "DenseLu::factor needs a square matrix");
        let mut lu = a.to_owned();
        let mut fwd = vec![0usize; n];
        let mut bwd = vec![0usize; n];
        let mut buf = MemBuffer::new(lu_factor::lu_in_place_scratch::<usize, T>(
            n,
            n,
            par,
            Default::default(),
        ));
        lu_factor::lu_in_place(
            lu.as_mut(),
            &mut fwd,
            &mut bwd,
            par,
            MemStack::new(&mut buf),
            Default::default(),
        );
        let f = DenseLu { lu, fwd, bwd, par };
        let ratio = f.pivot_ratio();
        if n > 0 && (ratio.is_nan() || ratio <= singular_below(n)) {
            return Err(FactorError::Singular { n, ratio });
        }
        Ok(f)
    }

    /// Factorizes the row-major `n x n` matrix `m`.
    pub fn factor_row_major(m: &[T], n: usize, par: Par) -> Result<Self, FactorError> {
        Self::factor(MatRef::from_row_major_slice(m, n, n), par)
    }

    /// The order of the matrix.
    pub fn n(&self) -> usize {
        self.lu.nrows()
    }

    /// `min |p_i| / max |p_i|` over the pivots of `U` (NaN when a pivot is not finite).
    pub fn pivot_ratio(&self) -> f64 {
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        for i in 0..self.n() {
            let p = faer::traits::math_utils::abs(&self.lu[(i, i)]);
            if !p.is_finite() {
                return f64::NAN;
            }
            lo = lo.min(p);
            hi = hi.max(p);
        }
        if self.n() == 0 { 1.0 } else { lo / hi }
    }

    /// Solves `A X = B` (`transpose`: `Aᵀ X = B`; `conj`: with `conj(A)`) in place.
    pub fn solve_in_place(&self, rhs: MatMut<'_, T>, transpose: bool, conj: bool) {
        let n = self.n();
        let k = rhs.ncols();
        let perm = PermRef::new_checked(&self.fwd, &self.bwd, n);
        let a = self.lu.as_ref();
        let c = if conj { Conj::Yes } else { Conj::No };
        if transpose {
            let mut buf = MemBuffer::new(lu_solve::solve_transpose_in_place_scratch::<usize, T>(
                n, k, self.par,
            ));
            lu_solve::solve_transpose_in_place_with_conj(
                a,
                a,
                perm,
                c,
                rhs,
                self.par,
                MemStack::new(&mut buf),
            );
        } else {
            let mut buf =
                MemBuffer::new(lu_solve::solve_in_place_scratch::<usize, T>(n, k, self.par));
            lu_solve::solve_in_place_with_conj(
                a,
                a,
                perm,
                c,
                rhs,
                self.par,
                MemStack::new(&mut buf),
            );
        }
    }

    /// Solves `A x = b` (or `Aᵀ x = b`) for one right-hand side, in place.
    pub fn solve_vec(&self, b: &mut [T], transpose: bool) {
        let n = b.len();
        let mut m = Mat::from_fn(n, 1, |i, _| b[i].clone());
        self.solve_in_place(m.as_mut(), transpose, false);
        for (i, v) in b.iter_mut().enumerate() {
            *v = m[(i, 0)].clone();
        }
    }
}

/// A dense Cholesky factorization `A = L Lᵀ` of a symmetric positive definite matrix.
#[derive(Clone, Debug)]
pub struct DenseLlt {
    l: Mat<f64>,
    par: Par,
}

impl DenseLlt {
    /// Factorizes the symmetric matrix `a` (its lower triangle is read).
    pub fn factor(a: MatRef<'_, f64>, par: Par) -> Result<Self, FactorError> {
        let n = a.nrows();
        assert_eq!(n, a.ncols(), "DenseLlt::factor needs a square matrix");
        let mut l = Mat::from_fn(n, n, |i, j| if i >= j { a[(i, j)] } else { 0.0 });
        let mut buf = MemBuffer::new(llt_factor::cholesky_in_place_scratch::<f64>(
            n,
            par,
            Default::default(),
        ));
        llt_factor::cholesky_in_place(
            l.as_mut(),
            Default::default(),
            par,
            MemStack::new(&mut buf),
            Default::default(),
        )
        .map_err(|e| match e {
            llt_factor::LltError::NonPositivePivot { index } => {
                FactorError::NotPositiveDefinite { n, index }
            }
        })?;
        Ok(DenseLlt { l, par })
    }

    /// The order of the matrix.
    pub fn n(&self) -> usize {
        self.l.nrows()
    }

    /// The lower-triangular factor `L`.
    pub fn l(&self) -> MatRef<'_, f64> {
        self.l.as_ref()
    }

    /// Solves `A X = B` in place.
    pub fn solve_in_place(&self, rhs: MatMut<'_, f64>) {
        let mut buf = MemBuffer::new(llt_solve::solve_in_place_scratch::<f64>(
            self.n(),
            rhs.ncols(),
            self.par,
        ));
        llt_solve::solve_in_place_with_conj(
            self.l.as_ref(),
            Conj::No,
            rhs,
            self.par,
            MemStack::new(&mut buf),
        );
    }

    /// `A⁻¹ b` for one right-hand side.
    pub fn solve(&self, b: &[f64]) -> Vec<f64> {
        let mut m = Mat::from_fn(b.len(), 1, |i, _| b[i]);
        self.solve_in_place(m.as_mut());
        (0..b.len()).map(|i| m[(i, 0)]).collect()
    }
}

/// The eigenvalues (increasing) and orthonormal eigenvectors (columns) of the symmetric
/// matrix `a` (lower triangle read).
pub fn symmetric_eigen(a: MatRef<'_, f64>, par: Par) -> Result<(Vec<f64>, Mat<f64>), FactorError> {
    use faer::linalg::evd;
    let n = a.nrows();
    assert_eq!(n, a.ncols(), "symmetric_eigen needs a square matrix");
    let mut s = faer::diag::Diag::<f64>::zeros(n);
    let mut u = Mat::<f64>::zeros(n, n);
    let mut buf = MemBuffer::new(evd::self_adjoint_evd_scratch::<f64>(
        n,
        evd::ComputeEigenvectors::Yes,
        par,
        Default::default(),
    ));
    evd::self_adjoint_evd(
        a,
        s.as_mut(),
        Some(u.as_mut()),
        par,
        MemStack::new(&mut buf),
        Default::default(),
    )
    .map_err(|_| FactorError::NoConvergence { n })?;
    Ok(((0..n).map(|i| s[i]).collect(), u))
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::c64;

    fn spd(n: usize) -> Mat<f64> {
        Mat::from_fn(n, n, |i, j| {
            if i == j {
                4.0 + i as f64
            } else {
                1.0 / (1.0 + (i as f64 - j as f64).abs())
            }
        })
    }

    #[test]
    fn lu_solves_and_transposed_solves_are_exact_to_rounding() {
        let n = 7;
        let a = Mat::from_fn(n, n, |i, j| {
            ((i * 3 + j * 5) % 7) as f64 + if i == j { 3.0 } else { 0.0 }
        });
        let lu = DenseLu::factor(a.as_ref(), Par::Seq).unwrap();
        let x: Vec<f64> = (0..n).map(|i| i as f64 - 2.5).collect();
        for t in [false, true] {
            let mut b: Vec<f64> = (0..n)
                .map(|i| {
                    (0..n)
                        .map(|j| if t { a[(j, i)] } else { a[(i, j)] } * x[j])
                        .sum()
                })
                .collect();
            lu.solve_vec(&mut b, t);
            for i in 0..n {
                assert!(
                    (b[i] - x[i]).abs() < 1e-13,
                    "transpose {t}: {} vs {}",
                    b[i],
                    x[i]
                );
            }
        }
    }

    #[test]
    fn a_singular_matrix_is_reported_with_its_pivot_ratio() {
        let a = Mat::from_fn(3, 3, |i, j| (i + j) as f64);
        let e = DenseLu::factor(a.as_ref(), Par::Seq).unwrap_err();
        assert!(matches!(e, FactorError::Singular { n: 3, .. }), "{e}");
        assert!(e.to_string().contains("singular"), "{e}");
        let nan = Mat::from_fn(2, 2, |i, j| if i == j { f64::NAN } else { 0.0 });
        assert!(DenseLu::factor(nan.as_ref(), Par::Seq).is_err());
    }

    #[test]
    fn complex_lu_solves_with_and_without_conjugation() {
        let n = 4;
        let a = Mat::from_fn(n, n, |i, j| {
            c64::new(if i == j { 5.0 } else { 1.0 }, (i as f64) - (j as f64))
        });
        let lu = DenseLu::factor(a.as_ref(), Par::Seq).unwrap();
        let x = Mat::from_fn(n, 1, |i, _| c64::new(i as f64, 1.0));
        for conj in [false, true] {
            let mut b = Mat::from_fn(n, 1, |i, _| {
                (0..n).fold(c64::new(0.0, 0.0), |s, j| {
                    let aij = if conj { a[(i, j)].conj() } else { a[(i, j)] };
                    s + aij * x[(j, 0)]
                })
            });
            lu.solve_in_place(b.as_mut(), false, conj);
            for i in 0..n {
                assert!((b[(i, 0)] - x[(i, 0)]).norm() < 1e-13);
            }
        }
    }

    #[test]
    fn cholesky_solves_and_rejects_an_indefinite_matrix() {
        let a = spd(6);
        let llt = DenseLlt::factor(a.as_ref(), Par::Seq).unwrap();
        let b: Vec<f64> = (0..6).map(|i| 1.0 + i as f64).collect();
        let x = llt.solve(&b);
        for i in 0..6 {
            let r: f64 = (0..6).map(|j| a[(i, j)] * x[j]).sum::<f64>() - b[i];
            assert!(r.abs() < 1e-13);
        }
        let mut bad = spd(3);
        bad[(2, 2)] = -1.0;
        let e = DenseLlt::factor(bad.as_ref(), Par::Seq).unwrap_err();
        assert!(
            matches!(e, FactorError::NotPositiveDefinite { n: 3, .. }),
            "{e}"
        );
    }

    #[test]
    fn symmetric_eigenpairs_reconstruct_the_matrix() {
        let a = spd(5);
        let (s, u) = symmetric_eigen(a.as_ref(), Par::Seq).unwrap();
        assert!(s.windows(2).all(|w| w[0] <= w[1]));
        for i in 0..5 {
            for j in 0..5 {
                let r: f64 = (0..5).map(|k| u[(i, k)] * s[k] * u[(j, k)]).sum();
                assert!((r - a[(i, j)]).abs() < 1e-12);
            }
        }
    }
}
