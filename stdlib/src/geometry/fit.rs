//! Least-squares fitting of a volume's control points to points with known parametric
//! coordinates (used to fit a displacement field in the geometry's own B-spline space).
//!
//! With `B` the basis matrix of the points (`P = B C`) and `D` the second differences of
//! the control grid along each parametric direction (`C_{i-1} - 2 C_i + C_{i+1}`), the fit
//! minimizes `|B C - X|² + λ s |D C|²`, so
//!
//! ```text
//! C = A⁻¹ Bᵀ X,   A = BᵀB + λ s DᵀD,   s = trace(BᵀB) / trace(DᵀD)
//! ```
//!
//! (`λ` is the dimensionless `smoothing`; the scale `s` makes it independent of the point
//! count). Second differences vanish on control points that are linear in their indices,
//! so such fields are fitted exactly whatever `λ`; otherwise a small `λ` (the default
//! 1e-6) barely moves the fit where the points determine the control points and fills
//! in, smoothly, those they do not reach. With `λ = 0` the points must determine every
//! control point (else the factorization fails, which is an error).
//!
//! The map `X -> C` is linear and fixed: `A` is factored once (sparse Cholesky, faer,
//! sequential, so results do not depend on the thread count), and the operator is a
//! [`LinearMap`] over it: vjp `X̄ = B A⁻¹ C̄`; jvp `Ċ = A⁻¹ Bᵀ Ẋ`.

use super::bspline::BSpline;
use super::error::{GeoResult, GeometryError};
use super::linear::LinearMap;
use super::sparse::{BasisMatrix, LinearKernel};
use super::{cp_shape, param_triples, volume_attr, volume_spec};
use eel_runtime::{Arity, Attr, AttrKind, AttrSpec, OpError, OpInfo, Operator, Registry, Shape};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{LltRef, SymbolicCholesky, factorize_symbolic_cholesky};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, Mat, Par, Side};
use std::fmt;
use std::sync::Arc;

/// The second-difference operator of a control grid with `counts` (one row per interior
/// point of every grid line along every direction with at least three points).
fn second_differences(counts: &[usize]) -> BasisMatrix {
    let n: usize = counts.iter().product();
    let d = counts.len();
    let mut strides = vec![1usize; d];
    for a in (0..d - 1).rev() {
        strides[a] = strides[a + 1] * counts[a + 1];
    }
    let mut row_ptr = vec![0];
    let mut cols = Vec::new();
    let mut vals = Vec::new();
    for a in 0..d {
        if counts[a] < 3 {
            continue;
        }
        for flat in 0..n {
            let i = (flat / strides[a]) % counts[a];
            if i == 0 || i + 1 == counts[a] {
                continue;
            }
            cols.extend([
                (flat - strides[a]) as u32,
                flat as u32,
                (flat + strides[a]) as u32,
            ]);
            vals.extend([1.0, -2.0, 1.0]);
            row_ptr.push(cols.len());
        }
    }
    BasisMatrix::from_csr(row_ptr.len() - 1, n, row_ptr, cols, vals)
}

/// A factored least-squares fit onto the control points of one B-spline.
pub struct Fit {
    basis: BasisMatrix,
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
    n_control: usize,
}

impl fmt::Debug for Fit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Fit")
            .field("points", &self.basis.rows())
            .field("control_points", &self.n_control)
            .finish()
    }
}

impl Fit {
    /// The fit of the control points of `v` (its bases; its control points are not used)
    /// to points at `params`, with smoothing `λ >= 0`.
    pub fn new(v: &BSpline, params: &[f64], smoothing: f64) -> GeoResult<Self> {
        if !(smoothing >= 0.0 && smoothing.is_finite()) {
            return Err(GeometryError::invalid(format!(
                "`smoothing` must be finite and non-negative, got {smoothing}"
            )));
        }
        let d = v.param_dims();
        let basis = v.basis_matrix(params, &vec![0; d])?;
        let n = v.n_control_points();
        let gram = basis.gram_lower();
        let mut entries: Vec<Triplet<usize, usize, f64>> = gram
            .iter()
            .map(|&(r, c, x)| Triplet::new(r, c, x))
            .collect();
        if smoothing > 0.0 {
            let dd = second_differences(&v.counts());
            let pen = dd.gram_lower();
            let trace = |g: &[(usize, usize, f64)]| -> f64 {
                g.iter().filter(|e| e.0 == e.1).map(|e| e.2).sum()
            };
            let (tb, td) = (trace(&gram), trace(&pen));
            if td > 0.0 {
                let s = smoothing * tb / td;
                entries.extend(pen.iter().map(|&(r, c, x)| Triplet::new(r, c, s * x)));
            } else {
                // No direction has three control points: a ridge keeps A definite.
                let s = smoothing * tb / n as f64;
                entries.extend((0..n).map(|i| Triplet::new(i, i, s)));
            }
        }
        let a = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &entries)
            .map_err(|e| GeometryError::numerical(format!("cannot assemble the fit: {e:?}")))?;
        let symbolic = factorize_symbolic_cholesky(
            a.symbolic(),
            Side::Lower,
            Default::default(),
            Default::default(),
        )
        .map_err(|e| GeometryError::numerical(format!("symbolic factorization failed: {e:?}")))?;
        let mut values = vec![0.0; symbolic.len_val()];
        let mut mem = MemBuffer::new(
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
        );
        symbolic
            .factorize_numeric_llt::<f64>(
                &mut values,
                a.as_ref(),
                Side::Lower,
                Default::default(),
                Par::Seq,
                MemStack::new(&mut mem),
                Default::default(),
            )
            .map_err(|_| {
                GeometryError::numerical(format!(
                    "the {} points do not determine all {n} control points (the normal matrix is not positive definite); give `smoothing` > 0",
                    basis.rows()
                ))
            })?;
        Ok(Fit {
            basis,
            symbolic,
            values,
            n_control: n,
        })
    }

    /// Points.
    pub fn n_points(&self) -> usize {
        self.basis.rows()
    }

    /// Control points.
    pub fn n_control(&self) -> usize {
        self.n_control
    }

    /// `y <- A⁻¹ y` for `width` right-hand sides stored row-major (one row per control point).
    fn solve_normal(&self, y: &mut [f64], width: usize) {
        let n = self.n_control;
        let mut m = Mat::from_fn(n, width, |i, j| y[i * width + j]);
        let mut mem = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(width, Par::Seq));
        LltRef::<'_, usize, f64>::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            m.as_mut(),
            Par::Seq,
            MemStack::new(&mut mem),
        );
        for i in 0..n {
            for j in 0..width {
                y[i * width + j] = m[(i, j)];
            }
        }
    }

    /// `C = A⁻¹ Bᵀ X` (`x`: points row-major, `width` coordinates; `c` overwritten).
    pub fn solve(&self, x: &[f64], width: usize, c: &mut [f64]) {
        self.basis.apply_transpose(x, width, c);
        self.solve_normal(c, width);
    }

    /// The adjoint `X̄ = B A⁻¹ C̄` (`xbar` overwritten).
    pub fn solve_adjoint(&self, cbar: &[f64], width: usize, xbar: &mut [f64]) {
        let mut y = cbar.to_vec();
        self.solve_normal(&mut y, width);
        self.basis.apply(&y, width, xbar);
    }
}

const NAME: &str = "geometry.fit";

/// The fit as a fixed linear map from points (`cols`) to control points (`rows`), for
/// [`LinearMap`]: `apply` solves, `apply_transpose` is the adjoint.
impl LinearKernel for Fit {
    fn rows(&self) -> usize {
        self.n_control
    }
    fn cols(&self) -> usize {
        self.basis.rows()
    }
    fn nnz(&self) -> usize {
        self.values.len()
    }
    fn apply(&self, x: &[f64], width: usize, y: &mut [f64]) {
        self.solve(x, width, y);
    }
    fn apply_transpose(&self, y: &[f64], width: usize, x: &mut [f64]) {
        self.solve_adjoint(y, width, x);
    }
}

/// The `geometry.fit` operator for a factored fit onto control points of shape `output`.
pub fn fit_op(fit: Arc<Fit>, output: Shape) -> Result<LinearMap, OpError> {
    let input = Shape::new(&[fit.n_points(), 3]);
    Ok(LinearMap::new(NAME, fit, 3, input, output)?.input_named("the points"))
}

pub(crate) fn register(r: &mut Registry) {
    r.register(OpInfo::new(
        NAME,
        "least-squares control points [n_u, n_v, n_w, 3] of points [n, 3] at fixed (u, v, w), with second-difference smoothing",
        Arity::Fixed(vec!["points"]),
        vec![
            volume_spec(),
            AttrSpec::required("points", AttrKind::Floats),
            AttrSpec::optional("smoothing", AttrKind::Float, Attr::Float(1e-6)),
        ],
        |a| {
            let v = volume_attr(NAME, a)?;
            let t = param_triples(NAME, "points", &v, a)?;
            let fit = Fit::new(&v, &t, a.float(NAME, "smoothing")?).map_err(|e| e.at(NAME))?;
            Ok(Arc::new(fit_op(Arc::new(fit), cp_shape(&v))?) as Arc<dyn Operator>)
        },
    ))
    .expect("geometry names are unique");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Basis, baseline_path, load_volume};
    use eel_runtime::check::Rng;
    use eel_runtime::{CheckOptions, check_operator};

    fn grid_params(n: [usize; 3]) -> Vec<f64> {
        let mut t = Vec::new();
        for i in 0..n[0] {
            for j in 0..n[1] {
                for k in 0..n[2] {
                    t.extend([
                        i as f64 / (n[0] - 1) as f64,
                        j as f64 / (n[1] - 1) as f64,
                        k as f64 / (n[2] - 1) as f64,
                    ]);
                }
            }
        }
        t
    }

    #[test]
    fn fitting_points_of_a_volume_recovers_its_control_points() {
        let v = load_volume(&baseline_path()).unwrap();
        // Twice as many samples as control points per direction determine them all.
        let t = grid_params([101, 29, 29]);
        let x = v.basis_matrix(&t, &[0, 0, 0]).unwrap();
        let mut pts = vec![0.0; x.rows() * 3];
        x.apply(v.control_points(), 3, &mut pts);
        let fit = Fit::new(&v, &t, 0.0).unwrap();
        let mut c = vec![0.0; v.control_points().len()];
        fit.solve(&pts, 3, &mut c);
        let err = c
            .iter()
            .zip(v.control_points())
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        eprintln!("fit recovers the baseline control points to {err:.1e}");
        assert!(err < 1e-12, "recovered control points differ by {err:e}");
        // With smoothing and points in a fifth of the volume only, control points that
        // are linear in their indices are still recovered exactly (the penalty vanishes
        // on them), everywhere.
        let part = &t[..3 * 29 * 29 * 20];
        let c = v.counts();
        let lin: Vec<f64> = (0..c[0] * c[1] * c[2])
            .flat_map(|f| {
                let (i, j, k) = (f / (c[1] * c[2]), (f / c[2]) % c[1], f % c[2]);
                [0.1 + 0.02 * i as f64, -0.3 * k as f64 + j as f64, 0.05]
            })
            .collect();
        let b = v.basis_matrix(part, &[0, 0, 0]).unwrap();
        let mut pts = vec![0.0; b.rows() * 3];
        b.apply(&lin, 3, &mut pts);
        let fit = Fit::new(&v, part, 1e-3).unwrap();
        let mut got = vec![0.0; lin.len()];
        fit.solve(&pts, 3, &mut got);
        let err = got
            .iter()
            .zip(&lin)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        // (The values reach 14; the extrapolated control points are determined by the
        // smoothing alone, with a condition number near 1/λ.)
        assert!(
            err < 1e-8,
            "index-linear control points recovered to {err:e}"
        );
    }

    #[test]
    fn too_few_points_without_smoothing_is_an_error() {
        let v = BSpline::new(
            vec![
                Basis::uniform(2, 4).unwrap(),
                Basis::uniform(2, 3).unwrap(),
                Basis::uniform(1, 3).unwrap(),
            ],
            3,
            vec![0.0; 108],
        )
        .unwrap();
        let mut rng = Rng::new(43);
        let t: Vec<f64> = (0..3 * 16).map(|_| rng.uniform(0.0, 1.0)).collect();
        let e = Fit::new(&v, &t, 0.0).unwrap_err();
        assert!(
            e.to_string()
                .contains("the 16 points do not determine all 36 control points"),
            "{e}"
        );
        // The smoothing fills in what the points leave open.
        assert!(Fit::new(&v, &t, 1e-6).is_ok());
    }

    #[test]
    fn fit_operator_derivatives() {
        let mut rng = Rng::new(41);
        let v = BSpline::new(
            vec![
                Basis::uniform(2, 5).unwrap(),
                Basis::uniform(2, 3).unwrap(),
                Basis::uniform(1, 3).unwrap(),
            ],
            3,
            vec![0.0; 135],
        )
        .unwrap();
        let t: Vec<f64> = (0..3 * 120).map(|_| rng.uniform(0.0, 1.0)).collect();
        let fit = Arc::new(Fit::new(&v, &t, 1e-2).unwrap());
        let op = Arc::new(fit_op(fit, Shape::new(&[5, 3, 3, 3])).unwrap());
        let x = rng.tensor([120, 3], -1.0, 1.0);
        // The map is linear: a large step has no truncation error and keeps the
        // differences clear of the solve's round-off.
        let opts = CheckOptions {
            step: 1e-2,
            ..CheckOptions::default()
        };
        let rep = check_operator(op, &[x], &opts).unwrap();
        eprintln!("{rep}");
        rep.verify_both_modes(1e-8, 1e-12).unwrap();
    }
}
