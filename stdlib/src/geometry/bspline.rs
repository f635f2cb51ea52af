//! B-spline bases with clamped knot vectors (any degree) and tensor-product B-splines in
//! one, two or three parametric directions: curves, surfaces and volumes.
//!
//! A basis of degree `p` on the knot vector `U = (U_0, ..., U_{n+p})` has `n` functions
//! `N_i^p`, defined by the Cox–de Boor recursion
//!
//! ```text
//! N_i^0(u) = 1 if U_i <= u < U_{i+1} (the last nonempty span also contains its right end), else 0
//! N_i^p(u) = (u - U_i) / (U_{i+p} - U_i) N_i^{p-1}(u) + (U_{i+p+1} - u) / (U_{i+p+1} - U_{i+1}) N_{i+1}^{p-1}(u)
//! ```
//!
//! (a term with a zero denominator is zero). *Clamped* means the first and the last `p + 1`
//! knots are equal, so the spline interpolates its end control points. At any `u` only the
//! `p + 1` functions `N_{s-p} .. N_s` of the knot span `s` (`U_s <= u < U_{s+1}`) are
//! nonzero; they are computed together, with their derivatives, by the triangular
//! schemes of Piegl & Tiller, *The NURBS Book*, algorithms A2.1–A2.3. The derivative of
//! order `k` is `d^k N_i^p / du^k = p!/(p-k)! sum_j a_{k,j} N_{i+j}^{p-k}`.
//!
//! A tensor-product B-spline with `d` parametric directions and control points
//! `C_{i_1 .. i_d}` in `R^m` is `P(t) = sum N_{i_1}(t_1) ... N_{i_d}(t_d) C_{i_1 .. i_d}`.
//! Control points are stored row-major over `(i_1, .., i_d)` with `m` coordinates each.
//! Evaluation at fixed parametric coordinates is linear in the control points:
//! [`BSpline::basis_matrix`] returns that map as a sparse matrix (one row per point, one
//! column per control point), so the derivative with respect to the control points is the
//! same matrix and its transpose. Parametric derivatives `dP/dt_j` are sparse matrices of
//! the same kind, with the derivative orders given per direction.

use super::error::{GeoResult, GeometryError};
use super::sparse::BasisMatrix;
use serde::{Deserialize, Serialize};

/// The largest supported degree (the basis routines keep their work arrays on the stack).
pub const MAX_DEGREE: usize = 12;

/// The most basis functions per direction (and the most points of one mesh operator).
pub const MAX_COUNT: usize = 10_000_000;

/// A B-spline basis: a degree and a clamped knot vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Basis {
    degree: usize,
    knots: Vec<f64>,
}

impl Basis {
    /// A basis of `degree` on `knots`, which must be finite, nondecreasing and clamped
    /// (the first and last `degree + 1` knots equal), with a nonempty domain, at least
    /// `degree + 1` functions, and no interior knot repeated more than `degree` times.
    pub fn new(degree: usize, knots: Vec<f64>) -> GeoResult<Self> {
        let p = degree;
        if p > MAX_DEGREE {
            return Err(GeometryError::invalid(format!(
                "degree {p} is above the supported maximum {MAX_DEGREE}"
            )));
        }
        if knots.len() < 2 * (p + 1) {
            return Err(GeometryError::invalid(format!(
                "a clamped knot vector of degree {p} needs at least {} knots, got {}",
                2 * (p + 1),
                knots.len()
            )));
        }
        if knots.iter().any(|k| !k.is_finite()) {
            return Err(GeometryError::invalid("knots must be finite"));
        }
        if let Some(i) = knots.windows(2).position(|w| w[1] < w[0]) {
            return Err(GeometryError::invalid(format!(
                "knots must be nondecreasing (knot {} = {} follows {})",
                i + 1,
                knots[i + 1],
                knots[i]
            )));
        }
        let m = knots.len();
        if knots[..=p].iter().any(|&k| k != knots[0])
            || knots[m - p - 1..].iter().any(|&k| k != knots[m - 1])
        {
            return Err(GeometryError::invalid(format!(
                "the knot vector is not clamped: the first and the last {} knots must be equal",
                p + 1
            )));
        }
        if knots[0] >= knots[m - 1] {
            return Err(GeometryError::invalid(
                "the knot vector spans an empty domain",
            ));
        }
        if knots[p + 1] <= knots[0] || knots[m - p - 2] >= knots[m - 1] {
            return Err(GeometryError::invalid(format!(
                "the end knots may be repeated only {} times (interior knots must lie inside the domain)",
                p + 1
            )));
        }
        // Interior multiplicities (knots strictly inside the domain).
        let mut i = p + 1;
        while i < m - p - 1 {
            let mut j = i;
            while j + 1 < m - p - 1 && knots[j + 1] == knots[i] {
                j += 1;
            }
            if j - i + 1 > p.max(1) {
                return Err(GeometryError::invalid(format!(
                    "interior knot {} is repeated {} times, more than the degree {p}",
                    knots[i],
                    j - i + 1
                )));
            }
            i = j + 1;
        }
        Ok(Basis { degree, knots })
    }

    /// The clamped basis of `degree` with `count` functions and uniformly spaced interior
    /// knots on `[0, 1]`.
    pub fn uniform(degree: usize, count: usize) -> GeoResult<Self> {
        if count > MAX_COUNT {
            return Err(GeometryError::invalid(format!(
                "{count} basis functions are more than the supported {MAX_COUNT}"
            )));
        }
        if count < degree + 1 {
            return Err(GeometryError::invalid(format!(
                "a basis of degree {degree} needs at least {} functions, got {count}",
                degree + 1
            )));
        }
        let spans = count - degree;
        let mut knots = vec![0.0; degree + 1];
        knots.extend((1..spans).map(|i| i as f64 / spans as f64));
        knots.extend(std::iter::repeat_n(1.0, degree + 1));
        Basis::new(degree, knots)
    }

    /// The degree `p`.
    pub fn degree(&self) -> usize {
        self.degree
    }

    /// The knot vector.
    pub fn knots(&self) -> &[f64] {
        &self.knots
    }

    /// The number of basis functions (control points along this direction).
    pub fn count(&self) -> usize {
        self.knots.len() - self.degree - 1
    }

    /// The parametric domain `[U_p, U_n]`.
    pub fn domain(&self) -> (f64, f64) {
        (self.knots[self.degree], self.knots[self.count()])
    }

    /// The Greville abscissae `(U_{i+1} + ... + U_{i+p}) / p` (the knots themselves for
    /// degree 0: the span midpoints). A spline whose control points are a linear function
    /// of these is that linear function (linear precision).
    pub fn greville(&self) -> Vec<f64> {
        let p = self.degree;
        (0..self.count())
            .map(|i| {
                if p == 0 {
                    0.5 * (self.knots[i] + self.knots[i + 1])
                } else {
                    self.knots[i + 1..=i + p].iter().sum::<f64>() / p as f64
                }
            })
            .collect()
    }

    /// `u` clamped to the domain.
    pub fn clamp(&self, u: f64) -> f64 {
        let (a, b) = self.domain();
        u.clamp(a, b)
    }

    /// The knot span `s` with `U_s <= u < U_{s+1}` (the last nonempty span at the right
    /// end); `u` is clamped to the domain first (Piegl & Tiller A2.1).
    pub fn span(&self, u: f64) -> usize {
        let p = self.degree;
        let n = self.count() - 1;
        let u = self.clamp(u);
        let k = &self.knots;
        // The end knots have multiplicity p + 1 exactly, so the first and the last spans
        // are nonempty.
        if u >= k[n + 1] {
            return n;
        }
        if u <= k[p] {
            return p;
        }
        let (mut lo, mut hi) = (p, n + 1);
        let mut mid = (lo + hi) / 2;
        while u < k[mid] || u >= k[mid + 1] {
            if u < k[mid] {
                hi = mid;
            } else {
                lo = mid;
            }
            mid = (lo + hi) / 2;
        }
        mid
    }

    /// The `p + 1` nonzero basis values at `u` into `out[..=p]`; returns the index of the
    /// first, `s - p` (Piegl & Tiller A2.2).
    pub fn eval(&self, u: f64, out: &mut [f64]) -> usize {
        let p = self.degree;
        let s = self.span(u);
        let u = self.clamp(u);
        let k = &self.knots;
        let mut left = [0.0; MAX_DEGREE + 1];
        let mut right = [0.0; MAX_DEGREE + 1];
        out[0] = 1.0;
        for j in 1..=p {
            left[j] = u - k[s + 1 - j];
            right[j] = k[s + j] - u;
            let mut saved = 0.0;
            for r in 0..j {
                let temp = out[r] / (right[r + 1] + left[j - r]);
                out[r] = saved + right[r + 1] * temp;
                saved = left[j - r] * temp;
            }
            out[j] = saved;
        }
        s - p
    }

    /// The nonzero basis values and their derivatives up to order `nd` at `u`:
    /// `out[k * (p + 1) + j]` is `d^k N_{s-p+j} / du^k` (zero for `k > p`). `out` needs
    /// `(nd + 1) * (p + 1)` entries. Returns `s - p` (Piegl & Tiller A2.3).
    pub fn eval_derivs(&self, u: f64, nd: usize, out: &mut [f64]) -> usize {
        let p = self.degree;
        let w = p + 1;
        let s = self.span(u);
        let u = self.clamp(u);
        let k = &self.knots;
        // ndu[j][r]: the upper triangle holds basis values, the lower knot differences.
        let mut ndu = [[0.0; MAX_DEGREE + 1]; MAX_DEGREE + 1];
        let mut left = [0.0; MAX_DEGREE + 1];
        let mut right = [0.0; MAX_DEGREE + 1];
        ndu[0][0] = 1.0;
        for j in 1..=p {
            left[j] = u - k[s + 1 - j];
            right[j] = k[s + j] - u;
            let mut saved = 0.0;
            for r in 0..j {
                ndu[j][r] = right[r + 1] + left[j - r];
                let temp = ndu[r][j - 1] / ndu[j][r];
                ndu[r][j] = saved + right[r + 1] * temp;
                saved = left[j - r] * temp;
            }
            ndu[j][j] = saved;
        }
        for j in 0..=p {
            out[j] = ndu[j][p];
        }
        for v in out[w..(nd + 1) * w].iter_mut() {
            *v = 0.0;
        }
        let top = nd.min(p);
        let mut a = [[0.0; MAX_DEGREE + 1]; 2];
        for r in 0..=p {
            let (mut s1, mut s2) = (0, 1);
            a[0][0] = 1.0;
            for kk in 1..=top {
                let mut d = 0.0;
                let rk = r as isize - kk as isize;
                let pk = p - kk;
                if r >= kk {
                    let rk = rk as usize;
                    a[s2][0] = a[s1][0] / ndu[pk + 1][rk];
                    d = a[s2][0] * ndu[rk][pk];
                }
                let j1 = if rk >= -1 { 1 } else { (-rk) as usize };
                let j2 = if r as isize - 1 <= pk as isize {
                    kk - 1
                } else {
                    p - r
                };
                for j in j1..=j2 {
                    let rj = (rk + j as isize) as usize;
                    a[s2][j] = (a[s1][j] - a[s1][j - 1]) / ndu[pk + 1][rj];
                    d += a[s2][j] * ndu[rj][pk];
                }
                if r <= pk {
                    a[s2][kk] = -a[s1][kk - 1] / ndu[pk + 1][r];
                    d += a[s2][kk] * ndu[r][pk];
                }
                out[kk * w + r] = d;
                std::mem::swap(&mut s1, &mut s2);
            }
        }
        let mut f = p as f64;
        for kk in 1..=top {
            for v in out[kk * w..(kk + 1) * w].iter_mut() {
                *v *= f;
            }
            f *= (p - kk) as f64;
        }
        s - p
    }
}

/// A tensor-product B-spline: one [`Basis`] per parametric direction (1 for a curve, 2 for
/// a surface, 3 for a volume) and control points with `dim` coordinates each.
#[derive(Clone, Debug, PartialEq)]
pub struct BSpline {
    bases: Vec<Basis>,
    dim: usize,
    control_points: Vec<f64>,
}

/// The nonzero tensor-product basis weights of one point: control point indices and
/// weights, in row-major order over the local `(p_1 + 1) x .. x (p_d + 1)` block.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BasisRow {
    /// Flat control point indices.
    pub indices: Vec<u32>,
    /// The weights (basis products, or their derivatives).
    pub weights: Vec<f64>,
}

impl BSpline {
    /// A B-spline from its bases and control points (`prod(count) * dim` numbers,
    /// row-major over the control point indices, `dim` coordinates each).
    pub fn new(bases: Vec<Basis>, dim: usize, control_points: Vec<f64>) -> GeoResult<Self> {
        if bases.is_empty() || bases.len() > 3 {
            return Err(GeometryError::invalid(format!(
                "a B-spline has 1, 2 or 3 parametric directions, got {}",
                bases.len()
            )));
        }
        if dim == 0 {
            return Err(GeometryError::invalid(
                "control points need at least one coordinate",
            ));
        }
        let n = bases
            .iter()
            .try_fold(1usize, |n, b| n.checked_mul(b.count()))
            .unwrap_or(usize::MAX);
        if n > MAX_COUNT {
            return Err(GeometryError::invalid("too many control points"));
        }
        if control_points.len() != n * dim {
            return Err(GeometryError::invalid(format!(
                "{} control point numbers given, the bases need {} x {dim} = {}",
                control_points.len(),
                n,
                n * dim
            )));
        }
        if control_points.iter().any(|x| !x.is_finite()) {
            return Err(GeometryError::invalid("control points must be finite"));
        }
        Ok(BSpline {
            bases,
            dim,
            control_points,
        })
    }

    /// A curve.
    pub fn curve(basis: Basis, dim: usize, control_points: Vec<f64>) -> GeoResult<Self> {
        BSpline::new(vec![basis], dim, control_points)
    }

    /// A surface.
    pub fn surface(u: Basis, v: Basis, dim: usize, control_points: Vec<f64>) -> GeoResult<Self> {
        BSpline::new(vec![u, v], dim, control_points)
    }

    /// A volume.
    pub fn volume(
        u: Basis,
        v: Basis,
        w: Basis,
        dim: usize,
        control_points: Vec<f64>,
    ) -> GeoResult<Self> {
        BSpline::new(vec![u, v, w], dim, control_points)
    }

    /// The bases, one per parametric direction.
    pub fn bases(&self) -> &[Basis] {
        &self.bases
    }

    /// The number of parametric directions.
    pub fn param_dims(&self) -> usize {
        self.bases.len()
    }

    /// Coordinates per control point.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Control point counts per direction.
    pub fn counts(&self) -> Vec<usize> {
        self.bases.iter().map(Basis::count).collect()
    }

    /// The number of control points.
    pub fn n_control_points(&self) -> usize {
        self.bases.iter().map(Basis::count).product()
    }

    /// The control points, flat.
    pub fn control_points(&self) -> &[f64] {
        &self.control_points
    }

    /// Replaces the control points (same count).
    pub fn set_control_points(&mut self, cp: Vec<f64>) -> GeoResult<()> {
        if cp.len() != self.control_points.len() {
            return Err(GeometryError::invalid(format!(
                "{} control point numbers given, {} expected",
                cp.len(),
                self.control_points.len()
            )));
        }
        self.control_points = cp;
        Ok(())
    }

    /// Control point `i` (flat index).
    pub fn control_point(&self, i: usize) -> &[f64] {
        &self.control_points[i * self.dim..(i + 1) * self.dim]
    }

    /// The parametric domain of each direction.
    pub fn domain(&self) -> Vec<(f64, f64)> {
        self.bases.iter().map(Basis::domain).collect()
    }

    /// The nonzero weights of the point at `t` for derivative orders `orders` (one per
    /// direction; all zero for the position).
    pub fn basis_row(&self, t: &[f64], orders: &[usize], row: &mut BasisRow) {
        let d = self.bases.len();
        debug_assert_eq!(t.len(), d);
        debug_assert_eq!(orders.len(), d);
        let mut first = [0usize; 3];
        let mut vals: [[f64; MAX_DEGREE + 1]; 3] = [[0.0; MAX_DEGREE + 1]; 3];
        let mut work = [0.0; (MAX_DEGREE + 2) * (MAX_DEGREE + 1)];
        for (a, b) in self.bases.iter().enumerate() {
            let w = b.degree + 1;
            if orders[a] == 0 {
                first[a] = b.eval(t[a], &mut vals[a]);
            } else {
                let k = orders[a].min(MAX_DEGREE + 1);
                first[a] = b.eval_derivs(t[a], k, &mut work[..(k + 1) * w]);
                vals[a][..w].copy_from_slice(&work[k * w..(k + 1) * w]);
            }
        }
        row.indices.clear();
        row.weights.clear();
        let counts: Vec<usize> = self.counts();
        let w: Vec<usize> = self.bases.iter().map(|b| b.degree + 1).collect();
        match d {
            1 => {
                for i in 0..w[0] {
                    row.indices.push((first[0] + i) as u32);
                    row.weights.push(vals[0][i]);
                }
            }
            2 => {
                for i in 0..w[0] {
                    for j in 0..w[1] {
                        row.indices
                            .push(((first[0] + i) * counts[1] + first[1] + j) as u32);
                        row.weights.push(vals[0][i] * vals[1][j]);
                    }
                }
            }
            _ => {
                for i in 0..w[0] {
                    for j in 0..w[1] {
                        let ab = vals[0][i] * vals[1][j];
                        let base = ((first[0] + i) * counts[1] + first[1] + j) * counts[2];
                        for k in 0..w[2] {
                            row.indices.push((base + first[2] + k) as u32);
                            row.weights.push(ab * vals[2][k]);
                        }
                    }
                }
            }
        }
    }

    /// The point (or parametric derivative of orders `orders`) at `t` into `out[..dim]`.
    pub fn evaluate_into(&self, t: &[f64], orders: &[usize], out: &mut [f64]) {
        let mut row = BasisRow::default();
        self.basis_row(t, orders, &mut row);
        let m = self.dim;
        out[..m].fill(0.0);
        for (&i, &w) in row.indices.iter().zip(&row.weights) {
            let c = &self.control_points[i as usize * m..(i as usize + 1) * m];
            for (o, &x) in out[..m].iter_mut().zip(c) {
                *o += w * x;
            }
        }
    }

    /// The point at `t` (clamped to the domain).
    pub fn evaluate(&self, t: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.dim];
        self.evaluate_into(t, &vec![0; self.bases.len()], &mut out);
        out
    }

    /// The points at many parametric points (`params`: one `param_dims`-tuple after the
    /// other), row-major with `dim` coordinates each.
    pub fn evaluate_many(&self, params: &[f64]) -> GeoResult<Vec<f64>> {
        let b = self.basis_matrix(params, &vec![0; self.bases.len()])?;
        let mut out = vec![0.0; b.rows() * self.dim];
        b.apply(&self.control_points, self.dim, &mut out);
        Ok(out)
    }

    /// The parametric derivative with orders `orders` (one per direction) at `t`.
    pub fn derivative(&self, t: &[f64], orders: &[usize]) -> Vec<f64> {
        let mut out = vec![0.0; self.dim];
        self.evaluate_into(t, orders, &mut out);
        out
    }

    /// The sparse map from control points to the points at the parametric coordinates
    /// `params` (`n * param_dims` numbers, one point after the other), or to their
    /// parametric derivatives of orders `orders`. Coordinates outside the domain are
    /// clamped to it.
    pub fn basis_matrix(&self, params: &[f64], orders: &[usize]) -> GeoResult<BasisMatrix> {
        let d = self.bases.len();
        if params.len() % d != 0 {
            return Err(GeometryError::invalid(format!(
                "{} parametric numbers are not a whole number of {d}-tuples",
                params.len()
            )));
        }
        if orders.len() != d {
            return Err(GeometryError::invalid(format!(
                "{} derivative orders for {d} parametric directions",
                orders.len()
            )));
        }
        if params.iter().any(|x| !x.is_finite()) {
            return Err(GeometryError::invalid(
                "parametric coordinates must be finite",
            ));
        }
        let n = params.len() / d;
        let per_row: usize = self.bases.iter().map(|b| b.degree + 1).product();
        let mut row_ptr = Vec::with_capacity(n + 1);
        let mut cols = Vec::with_capacity(n * per_row);
        let mut vals = Vec::with_capacity(n * per_row);
        row_ptr.push(0);
        let mut row = BasisRow::default();
        for t in params.chunks_exact(d) {
            self.basis_row(t, orders, &mut row);
            for (&i, &w) in row.indices.iter().zip(&row.weights) {
                if w != 0.0 {
                    cols.push(i);
                    vals.push(w);
                }
            }
            row_ptr.push(cols.len());
        }
        Ok(BasisMatrix::from_csr(
            n,
            self.n_control_points(),
            row_ptr,
            cols,
            vals,
        ))
    }

    /// The bounding box of the control points (which contains the spline): per coordinate
    /// `(min, max)`.
    pub fn control_bounds(&self) -> Vec<(f64, f64)> {
        let m = self.dim;
        let mut b = vec![(f64::INFINITY, f64::NEG_INFINITY); m];
        for c in self.control_points.chunks_exact(m) {
            for (bb, &x) in b.iter_mut().zip(c) {
                bb.0 = bb.0.min(x);
                bb.1 = bb.1.max(x);
            }
        }
        b
    }

    /// The B-spline as JSON in the format of `models/eel/data/baseline_volume.json`.
    pub fn to_json(&self) -> String {
        let kind = match self.bases.len() {
            1 => "bspline_curve",
            2 => "bspline_surface",
            _ => "bspline_volume",
        };
        let mut shape = self.counts();
        shape.push(self.dim);
        let file = SplineFile {
            kind: kind.to_string(),
            degree: self.bases.iter().map(Basis::degree).collect(),
            knots: self.bases.iter().map(|b| b.knots.clone()).collect(),
            control_points_shape: shape,
            control_points: ControlPoints::Nested(
                self.control_points
                    .chunks_exact(self.dim)
                    .map(<[f64]>::to_vec)
                    .collect(),
            ),
            layout: Some(format!(
                "row-major over the {} parametric indices, {} coordinates per point",
                self.bases.len(),
                self.dim
            )),
        };
        serde_json::to_string(&file).expect("a B-spline serializes")
    }

    /// A B-spline from JSON: `degree` (one per direction), `knots` (one clamped vector per
    /// direction), `control_points_shape` (`[n_1, .., n_d, dim]`) and `control_points`
    /// (row-major, either one list per point or one flat list).
    pub fn from_json(text: &str) -> GeoResult<Self> {
        let f: SplineFile = serde_json::from_str(text)
            .map_err(|e| GeometryError::Io(format!("not a B-spline JSON file: {e}")))?;
        if f.degree.len() != f.knots.len() {
            return Err(GeometryError::invalid(format!(
                "{} degrees but {} knot vectors",
                f.degree.len(),
                f.knots.len()
            )));
        }
        let d = f.degree.len();
        if f.control_points_shape.len() != d + 1 {
            return Err(GeometryError::invalid(format!(
                "control_points_shape {:?} should have {} entries (counts and coordinates)",
                f.control_points_shape,
                d + 1
            )));
        }
        let bases = f
            .degree
            .iter()
            .zip(f.knots)
            .map(|(&p, k)| Basis::new(p, k))
            .collect::<GeoResult<Vec<_>>>()?;
        for (a, b) in bases.iter().enumerate() {
            if b.count() != f.control_points_shape[a] {
                return Err(GeometryError::invalid(format!(
                    "direction {a}: the knots give {} control points, control_points_shape says {}",
                    b.count(),
                    f.control_points_shape[a]
                )));
            }
        }
        let dim = f.control_points_shape[d];
        let cp = match f.control_points {
            ControlPoints::Flat(v) => v,
            ControlPoints::Nested(v) => {
                if let Some(i) = v.iter().position(|p| p.len() != dim) {
                    return Err(GeometryError::invalid(format!(
                        "control point {i} has {} coordinates, {dim} expected",
                        v[i].len()
                    )));
                }
                v.concat()
            }
        };
        BSpline::new(bases, dim, cp)
    }

    /// Reads a B-spline JSON file.
    pub fn read(path: &std::path::Path) -> GeoResult<Self> {
        let text = crate::io::read_text(path).map_err(GeometryError::Io)?;
        BSpline::from_json(&text).map_err(|e| match e {
            GeometryError::Io(m) | GeometryError::Invalid(m) => {
                GeometryError::Io(format!("`{}`: {m}", path.display()))
            }
            other => other,
        })
    }
}

#[derive(Serialize, Deserialize)]
struct SplineFile {
    kind: String,
    degree: Vec<usize>,
    knots: Vec<Vec<f64>>,
    control_points_shape: Vec<usize>,
    control_points: ControlPoints,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    layout: Option<String>,
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum ControlPoints {
    Flat(Vec<f64>),
    Nested(Vec<Vec<f64>>),
}

#[cfg(test)]
mod tests {
    use super::*;
    use eel_runtime::check::Rng;

    /// A random clamped knot vector with `count` functions on `[a, b]` (some interior
    /// knots repeated up to the degree).
    fn random_basis(rng: &mut Rng, p: usize, count: usize, a: f64, b: f64) -> Basis {
        let spans = count - p;
        let mut interior: Vec<f64> = (1..spans).map(|_| rng.uniform(a, b)).collect();
        interior.sort_by(f64::total_cmp);
        if p >= 2 && interior.len() >= 2 {
            interior[1] = interior[0]; // a double knot
        }
        let mut k = vec![a; p + 1];
        k.extend(interior);
        k.extend(std::iter::repeat_n(b, p + 1));
        Basis::new(p, k).unwrap()
    }

    /// The Cox–de Boor recursion straight from its definition (independent of A2.2).
    fn cox_de_boor(k: &[f64], i: usize, p: usize, u: f64, last: usize) -> f64 {
        if p == 0 {
            let end = u == k[k.len() - 1];
            return if (k[i] <= u && u < k[i + 1]) || (end && i == last) {
                1.0
            } else {
                0.0
            };
        }
        let mut v = 0.0;
        let d1 = k[i + p] - k[i];
        if d1 > 0.0 {
            v += (u - k[i]) / d1 * cox_de_boor(k, i, p - 1, u, last);
        }
        let d2 = k[i + p + 1] - k[i + 1];
        if d2 > 0.0 {
            v += (k[i + p + 1] - u) / d2 * cox_de_boor(k, i + 1, p - 1, u, last);
        }
        v
    }

    /// de Boor's algorithm for a curve (repeated linear interpolation of control points,
    /// independent of the basis functions).
    fn de_boor(b: &Basis, cp: &[Vec<f64>], u: f64) -> Vec<f64> {
        let p = b.degree();
        let k = b.knots();
        let s = b.span(u);
        let u = b.clamp(u);
        let mut d: Vec<Vec<f64>> = (0..=p).map(|j| cp[j + s - p].clone()).collect();
        for r in 1..=p {
            for j in (r..=p).rev() {
                let lo = k[j + s - p];
                let hi = k[j + 1 + s - r];
                let alpha = (u - lo) / (hi - lo);
                let (a, bb) = d.split_at_mut(j);
                for (x, y) in bb[0].iter_mut().zip(&a[j - 1]) {
                    *x = (1.0 - alpha) * y + alpha * *x;
                }
            }
        }
        d[p].clone()
    }

    /// A volume evaluated by de Boor along w, then v, then u.
    fn de_boor_volume(v: &BSpline, t: &[f64]) -> Vec<f64> {
        let c = v.counts();
        let m = v.dim();
        let b = v.bases();
        let mut plane = Vec::new();
        for i in 0..c[0] {
            let mut line = Vec::new();
            for j in 0..c[1] {
                let col: Vec<Vec<f64>> = (0..c[2])
                    .map(|k| v.control_point((i * c[1] + j) * c[2] + k).to_vec())
                    .collect();
                line.push(de_boor(&b[2], &col, t[2]));
            }
            plane.push(de_boor(&b[1], &line, t[1]));
        }
        let r = de_boor(&b[0], &plane, t[0]);
        assert_eq!(r.len(), m);
        r
    }

    fn random_volume(rng: &mut Rng, p: [usize; 3], n: [usize; 3]) -> BSpline {
        let bases: Vec<Basis> = (0..3)
            .map(|a| random_basis(rng, p[a], n[a], 0.0, 1.0))
            .collect();
        let cp: Vec<f64> = (0..n[0] * n[1] * n[2] * 3)
            .map(|_| rng.uniform(-1.0, 1.0))
            .collect();
        BSpline::new(bases, 3, cp).unwrap()
    }

    #[test]
    fn basis_values_match_the_recursive_definition_and_sum_to_one() {
        let mut rng = Rng::new(3);
        let mut worst: f64 = 0.0;
        let mut worst_sum: f64 = 0.0;
        for p in 0..=5 {
            for count in [p + 1, p + 2, p + 7] {
                let b = random_basis(&mut rng, p, count, -0.5, 2.0);
                let k = b.knots().to_vec();
                let mut us: Vec<f64> = (0..40).map(|_| rng.uniform(-0.5, 2.0)).collect();
                // The ends and every knot (right-continuity at knots, the closed end).
                us.extend(k.iter().copied());
                for u in us {
                    let mut vals = [0.0; MAX_DEGREE + 1];
                    let f = b.eval(u, &mut vals);
                    let last = b.span(2.0);
                    let sum: f64 = vals[..=p].iter().sum();
                    worst_sum = worst_sum.max((sum - 1.0).abs());
                    for i in 0..b.count() {
                        let exact = cox_de_boor(&k, i, p, u, last);
                        let ours = if i >= f && i <= f + p {
                            vals[i - f]
                        } else {
                            0.0
                        };
                        worst = worst.max((exact - ours).abs());
                    }
                }
            }
        }
        eprintln!("basis vs recursive Cox–de Boor {worst:.1e}, partition of unity {worst_sum:.1e}");
        assert!(worst < 1e-14, "basis vs recursive Cox–de Boor: {worst:e}");
        assert!(worst_sum < 1e-14, "partition of unity: {worst_sum:e}");
    }

    #[test]
    fn derivatives_of_basis_functions_match_finite_differences() {
        let mut rng = Rng::new(5);
        let mut worst: f64 = 0.0;
        for p in 1..=5 {
            let b = random_basis(&mut rng, p, p + 6, 0.0, 1.0);
            let w = p + 1;
            for _ in 0..30 {
                let u = rng.uniform(0.02, 0.98);
                let s = b.span(u);
                // Stay inside one span so that the finite difference sees one polynomial.
                let h = 1e-6 * (b.knots()[s + 1] - b.knots()[s]);
                if u - h < b.knots()[s] || u + h >= b.knots()[s + 1] {
                    continue;
                }
                let nd = p.min(3);
                let mut d0 = vec![0.0; (nd + 1) * w];
                let mut dp = vec![0.0; (nd + 1) * w];
                let mut dm = vec![0.0; (nd + 1) * w];
                b.eval_derivs(u, nd, &mut d0);
                b.eval_derivs(u + h, nd, &mut dp);
                b.eval_derivs(u - h, nd, &mut dm);
                let mut v0 = [0.0; MAX_DEGREE + 1];
                b.eval(u, &mut v0);
                for j in 0..w {
                    assert!((d0[j] - v0[j]).abs() < 1e-15);
                }
                for k in 1..=nd {
                    let scale = d0[k * w..(k + 1) * w]
                        .iter()
                        .fold(1.0f64, |m, x| m.max(x.abs()));
                    for j in 0..w {
                        let fd = (dp[(k - 1) * w + j] - dm[(k - 1) * w + j]) / (2.0 * h);
                        worst = worst.max((fd - d0[k * w + j]).abs() / scale);
                    }
                }
                // Derivatives beyond the degree vanish.
                let mut big = vec![1.0; (p + 2) * w];
                b.eval_derivs(u, p + 1, &mut big);
                assert!(big[(p + 1) * w..].iter().all(|&x| x == 0.0));
            }
        }
        eprintln!("basis derivatives vs central differences {worst:.1e}");
        assert!(
            worst < 1e-6,
            "basis derivatives vs central differences: {worst:e}"
        );
    }

    #[test]
    fn volume_evaluation_matches_de_boor() {
        let mut rng = Rng::new(11);
        let mut worst: f64 = 0.0;
        for (p, n) in [
            ([2, 2, 2], [6, 5, 4]),
            ([1, 3, 2], [3, 7, 5]),
            ([3, 1, 4], [5, 2, 6]),
            ([0, 2, 1], [3, 3, 2]),
        ] {
            let v = random_volume(&mut rng, p, n);
            for _ in 0..50 {
                let t = [
                    rng.uniform(0.0, 1.0),
                    rng.uniform(0.0, 1.0),
                    rng.uniform(0.0, 1.0),
                ];
                let a = v.evaluate(&t);
                let b = de_boor_volume(&v, &t);
                for (x, y) in a.iter().zip(&b) {
                    worst = worst.max((x - y).abs());
                }
            }
            // The corners interpolate the corner control points (clamped knots).
            let c = v.counts();
            let last = ((c[0] - 1) * c[1] + c[1] - 1) * c[2] + c[2] - 1;
            if p.iter().all(|&d| d > 0) {
                let e = v.evaluate(&[1.0, 1.0, 1.0]);
                for (x, y) in e.iter().zip(v.control_point(last)) {
                    assert!((x - y).abs() < 1e-14);
                }
                let e = v.evaluate(&[0.0, 0.0, 0.0]);
                for (x, y) in e.iter().zip(v.control_point(0)) {
                    assert!((x - y).abs() < 1e-14);
                }
            }
        }
        eprintln!("volume evaluation vs de Boor {worst:.1e}");
        assert!(worst < 1e-13, "volume vs de Boor: {worst:e}");
    }

    #[test]
    fn parametric_derivatives_match_finite_differences() {
        let mut rng = Rng::new(13);
        let v = random_volume(&mut rng, [2, 3, 2], [7, 6, 5]);
        let mut worst: f64 = 0.0;
        for _ in 0..40 {
            let t = [
                rng.uniform(0.1, 0.9),
                rng.uniform(0.1, 0.9),
                rng.uniform(0.1, 0.9),
            ];
            for a in 0..3 {
                let mut orders = [0, 0, 0];
                orders[a] = 1;
                let d = v.derivative(&t, &orders);
                let h = 1e-6;
                let mut tp = t;
                tp[a] += h;
                let mut tm = t;
                tm[a] -= h;
                let (p, m) = (v.evaluate(&tp), v.evaluate(&tm));
                for c in 0..3 {
                    let fd = (p[c] - m[c]) / (2.0 * h);
                    worst = worst.max((fd - d[c]).abs() / d[c].abs().max(1.0));
                }
                // Mixed second derivative d2P/(dt_a dt_b) against differences of dP/dt_b.
                let b = (a + 1) % 3;
                let mut ob = [0, 0, 0];
                ob[b] = 1;
                let mut mixed = ob;
                mixed[a] += 1;
                let dd = v.derivative(&t, &mixed);
                let (p, m) = (v.derivative(&tp, &ob), v.derivative(&tm, &ob));
                for c in 0..3 {
                    let fd = (p[c] - m[c]) / (2.0 * h);
                    worst = worst.max((fd - dd[c]).abs() / dd[c].abs().max(1.0));
                }
            }
        }
        // Kinks at knots can sit inside the stencil; with these random knots they do not.
        eprintln!("dP/dt and d2P/dt2 vs central differences {worst:.1e}");
        assert!(worst < 1e-5, "dP/dt vs central differences: {worst:e}");
    }

    #[test]
    fn curves_and_surfaces_share_the_machinery() {
        let mut rng = Rng::new(17);
        let b = random_basis(&mut rng, 3, 8, 0.0, 1.0);
        let cp: Vec<Vec<f64>> = (0..8)
            .map(|_| vec![rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)])
            .collect();
        let c = BSpline::curve(b.clone(), 2, cp.concat()).unwrap();
        for _ in 0..20 {
            let u = rng.uniform(0.0, 1.0);
            let a = c.evaluate(&[u]);
            let e = de_boor(&b, &cp, u);
            assert!((a[0] - e[0]).abs() < 1e-14 && (a[1] - e[1]).abs() < 1e-14);
        }
        // A surface of constant control points is that constant (partition of unity).
        let s = BSpline::surface(
            Basis::uniform(2, 5).unwrap(),
            Basis::uniform(1, 3).unwrap(),
            1,
            vec![2.5; 15],
        )
        .unwrap();
        assert!((s.evaluate(&[0.37, 0.81])[0] - 2.5).abs() < 1e-15);
    }

    #[test]
    fn greville_abscissae_give_linear_precision() {
        for (p, n) in [(1, 4), (2, 7), (3, 9), (0, 5)] {
            let b = Basis::uniform(p, n).unwrap();
            let g = b.greville();
            let cp: Vec<f64> = g.iter().map(|x| 3.0 * x - 1.0).collect();
            let c = BSpline::curve(b, 1, cp).unwrap();
            if p > 0 {
                for u in [0.0, 0.13, 0.5, 0.77, 1.0] {
                    assert!((c.evaluate(&[u])[0] - (3.0 * u - 1.0)).abs() < 1e-14);
                }
            }
        }
    }

    #[test]
    fn json_round_trip_and_bad_input() {
        let mut rng = Rng::new(19);
        let v = random_volume(&mut rng, [2, 1, 3], [4, 3, 5]);
        let back = BSpline::from_json(&v.to_json()).unwrap();
        assert_eq!(back, v);
        // A flat control point list is accepted too.
        let flat = r#"{"kind": "bspline_curve", "degree": [1], "knots": [[0, 0, 1, 1]],
                "control_points_shape": [2, 2], "control_points": [0, 0, 1, 2]}"#;
        let c = BSpline::from_json(flat).unwrap();
        assert_eq!(c.evaluate(&[0.5]), vec![0.5, 1.0]);
        let e = Basis::new(2, vec![0.0, 0.0, 0.5, 1.0, 1.0, 1.0]).unwrap_err();
        assert!(e.to_string().contains("not clamped"), "{e}");
        let e = Basis::new(1, vec![0.0, 0.0, 0.7, 0.5, 1.0, 1.0]).unwrap_err();
        assert!(e.to_string().contains("nondecreasing"), "{e}");
        let e = Basis::new(1, vec![0.0, 0.0, 0.5, 0.5, 1.0, 1.0]).unwrap_err();
        assert!(e.to_string().contains("repeated 2 times"), "{e}");
        let bad = flat.replace("[2, 2]", "[3, 2]");
        let e = BSpline::from_json(&bad).unwrap_err();
        assert!(
            e.to_string().contains("the knots give 2 control points"),
            "{e}"
        );
        let e = BSpline::from_json("{").unwrap_err();
        assert!(e.to_string().contains("not a B-spline JSON file"), "{e}");
    }
}
