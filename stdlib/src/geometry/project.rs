//! Projection of physical points to parametric coordinates of a volume:
//! `t*(X) = argmin_{t in [0,1]^3} f(t) = 1/2 |P(t) - X|^2`.
//!
//! **Algorithm.** Seeds are the volume evaluated at the Greville abscissae of its control
//! points (one per control point); the `SEEDS` nearest to `X` start a bounded Newton
//! method, and the best result wins. Each Newton step solves `H_FF δ_F = -g_F` on the free
//! coordinates `F` (those not held at a bound by a gradient pointing outward), with the
//! gradient `g = Jᵀ r`, the residual `r = P - X`, the Jacobian `J = dP/dt` and the exact
//! Hessian `H = JᵀJ + sum_c r_c ∇²P_c`; where `H_FF` is not positive definite the
//! Gauss–Newton matrix `(JᵀJ)_FF` (with a small ridge) replaces it. A backtracking line
//! search on `f` along the path clamped to the unit cube makes every step a descent. A
//! point farther from the volume than `max_relative_distance` times the diagonal of the
//! control points' bounding box is an error naming the point, its distance and the
//! nearest point found.
//!
//! **Derivatives** (implicit function theorem on the stationarity `G(t, X, C) = Jᵀ r = 0`
//! restricted to the free coordinates; a coordinate at a bound has zero derivative):
//! `H dt = Jᵀ dX - sum_a [∂N_a (r · dC_a) + N_a (Jᵀ dC_a)]`, so with `λ = H_FF⁻¹ t̄_F`
//! (zero on bound coordinates) the vjp is `X̄ = J λ` and
//! `C̄_a = -[(sum_i λ_i ∂_i N_a) r + N_a (J λ)]`; the jvp is the first formula. Both read
//! the saved `t`, `r`, `J` and `H_FF⁻¹` of every point (the basis values at `t` are
//! recomputed).

use super::bspline::{BSpline, MAX_DEGREE};
use super::error::{GeoResult, GeometryError};
use super::{cp_shape, volume_attr, volume_spec};
use eel_runtime::operator::{
    DerivArgs, InputCotangents, OutputTangents, Saved, Uses, expect_arity,
};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, OpError, OpInfo, Operator, Registry, Shape, Tensor,
};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use std::sync::Arc;

/// Newton starts per point (the nearest seeds), and the most tried when none of them
/// reaches the point.
const SEEDS: usize = 4;
const MORE_SEEDS: usize = 16;
/// Newton iterations per start.
const MAX_ITERATIONS: usize = 60;

/// The value, first and second parametric derivatives of a volume at `t`.
#[derive(Clone, Copy, Debug)]
pub struct Local {
    /// `P(t)`.
    pub p: Vector3<f64>,
    /// `J[:, i] = dP/dt_i`.
    pub j: Matrix3<f64>,
    /// `d2[i][k] = d²P/(dt_i dt_k)`.
    pub d2: [[Vector3<f64>; 3]; 3],
}

/// Calls `f(flat control point index, d)` for every control point whose basis function
/// is nonzero at `t`, with `d` = the basis function and its derivatives
/// `[N, N_u, N_v, N_w, N_uu, N_vv, N_ww, N_uv, N_uw, N_vw]`.
pub(crate) fn for_each_term(v: &BSpline, t: &[f64; 3], mut f: impl FnMut(usize, &[f64; 10])) {
    let mut first = [0; 3];
    let mut vals = [[0.0; 3 * (MAX_DEGREE + 1)]; 3];
    let w: [usize; 3] = [0, 1, 2].map(|a| v.bases()[a].degree() + 1);
    for (a, b) in v.bases().iter().enumerate() {
        first[a] = b.eval_derivs(t[a], 2, &mut vals[a][..3 * w[a]]);
    }
    let c = v.counts();
    let n = |dir: usize, ord: usize, i: usize| vals[dir][ord * w[dir] + i];
    for a in 0..w[0] {
        let (u0, u1, u2) = (n(0, 0, a), n(0, 1, a), n(0, 2, a));
        for b in 0..w[1] {
            let (v0, v1, v2) = (n(1, 0, b), n(1, 1, b), n(1, 2, b));
            let base = ((first[0] + a) * c[1] + first[1] + b) * c[2] + first[2];
            for k in 0..w[2] {
                let (w0, w1, w2) = (n(2, 0, k), n(2, 1, k), n(2, 2, k));
                f(
                    base + k,
                    &[
                        u0 * v0 * w0,
                        u1 * v0 * w0,
                        u0 * v1 * w0,
                        u0 * v0 * w1,
                        u2 * v0 * w0,
                        u0 * v2 * w0,
                        u0 * v0 * w2,
                        u1 * v1 * w0,
                        u1 * v0 * w1,
                        u0 * v1 * w1,
                    ],
                );
            }
        }
    }
}

/// `P`, `dP/dt` and `d²P/dt²` at `t` (three parametric directions, three coordinates).
pub fn local(v: &BSpline, t: &[f64; 3]) -> Local {
    let cp = v.control_points();
    let mut p = Vector3::zeros();
    let mut j = Matrix3::zeros();
    let mut d2 = [[Vector3::zeros(); 3]; 3];
    for_each_term(v, t, |idx, d| {
        let x = Vector3::new(cp[3 * idx], cp[3 * idx + 1], cp[3 * idx + 2]);
        p += x * d[0];
        for i in 0..3 {
            j.column_mut(i).axpy(d[1 + i], &x, 1.0);
            d2[i][i] += x * d[4 + i];
        }
        d2[0][1] += x * d[7];
        d2[0][2] += x * d[8];
        d2[1][2] += x * d[9];
    });
    d2[1][0] = d2[0][1];
    d2[2][0] = d2[0][2];
    d2[2][1] = d2[1][2];
    Local { p, j, d2 }
}

/// The result of projecting one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projected {
    /// Parametric coordinates.
    pub t: [f64; 3],
    /// The nearest point `P(t)`.
    pub point: [f64; 3],
    /// `|P(t) - X|`.
    pub distance: f64,
    /// Coordinates held at a bound (zero derivative).
    pub at_bound: [bool; 3],
}

/// Projects points onto one volume (seeds computed once).
pub struct Projector<'a> {
    v: &'a BSpline,
    lo: [f64; 3],
    hi: [f64; 3],
    seeds: Vec<([f64; 3], [f64; 3])>,
}

impl<'a> Projector<'a> {
    /// A projector for the volume `v` (three parametric directions, three coordinates).
    pub fn new(v: &'a BSpline) -> GeoResult<Self> {
        if v.param_dims() != 3 || v.dim() != 3 {
            return Err(GeometryError::invalid(
                "projection needs a volume with three coordinates",
            ));
        }
        let g: Vec<Vec<f64>> = v.bases().iter().map(|b| b.greville()).collect();
        let mut seeds = Vec::with_capacity(g[0].len() * g[1].len() * g[2].len());
        for &a in &g[0] {
            for &b in &g[1] {
                for &c in &g[2] {
                    let t = [a, b, c];
                    let p = v.evaluate(&t);
                    seeds.push((t, [p[0], p[1], p[2]]));
                }
            }
        }
        let d = v.domain();
        Ok(Projector {
            v,
            lo: [d[0].0, d[1].0, d[2].0],
            hi: [d[0].1, d[1].1, d[2].1],
            seeds,
        })
    }

    fn clamp(&self, t: [f64; 3]) -> [f64; 3] {
        [
            t[0].clamp(self.lo[0], self.hi[0]),
            t[1].clamp(self.lo[1], self.hi[1]),
            t[2].clamp(self.lo[2], self.hi[2]),
        ]
    }

    fn objective(&self, t: &[f64; 3], x: &Vector3<f64>) -> f64 {
        let p = self.v.evaluate(t);
        0.5 * ((p[0] - x[0]).powi(2) + (p[1] - x[1]).powi(2) + (p[2] - x[2]).powi(2))
    }

    /// Which coordinates sit at a bound with the gradient pushing outward.
    fn bound_set(&self, t: &[f64; 3], g: &Vector3<f64>) -> [bool; 3] {
        let mut b = [false; 3];
        for i in 0..3 {
            b[i] = (t[i] <= self.lo[i] && g[i] > 0.0) || (t[i] >= self.hi[i] && g[i] < 0.0);
        }
        b
    }

    /// The Newton step on the free coordinates.
    fn step(
        h: &Matrix3<f64>,
        gn: &Matrix3<f64>,
        g: &Vector3<f64>,
        bound: &[bool; 3],
    ) -> Vector3<f64> {
        let reduce = |m: &Matrix3<f64>| {
            let mut r = *m;
            for i in 0..3 {
                if bound[i] {
                    for k in 0..3 {
                        r[(i, k)] = 0.0;
                        r[(k, i)] = 0.0;
                    }
                    r[(i, i)] = 1.0;
                }
            }
            r
        };
        let mut gf = *g;
        for i in 0..3 {
            if bound[i] {
                gf[i] = 0.0;
            }
        }
        if let Some(c) = reduce(h).cholesky() {
            return -c.solve(&gf);
        }
        let mut m = reduce(gn);
        let ridge = 1e-12 * m.trace().abs().max(f64::MIN_POSITIVE);
        for i in 0..3 {
            m[(i, i)] += ridge;
        }
        match m.cholesky() {
            Some(c) => -c.solve(&gf),
            None => -gf,
        }
    }

    fn newton(&self, x: &Vector3<f64>, seed: [f64; 3]) -> ([f64; 3], f64) {
        let mut t = self.clamp(seed);
        let mut f = self.objective(&t, x);
        for _ in 0..MAX_ITERATIONS {
            if f == 0.0 {
                break;
            }
            let l = local(self.v, &t);
            let r = l.p - x;
            let g = l.j.transpose() * r;
            let gn = l.j.transpose() * l.j;
            let mut h = gn;
            for i in 0..3 {
                for k in 0..3 {
                    h[(i, k)] += r.dot(&l.d2[i][k]);
                }
            }
            let bound = self.bound_set(&t, &g);
            let d = Self::step(&h, &gn, &g, &bound);
            let mut alpha = 1.0;
            let mut accepted = None;
            // Near the minimum f stops resolving t (its changes fall below its round-off):
            // a full step that keeps f within round-off and shrinks the gradient is taken.
            let tn = self.clamp([t[0] + d[0], t[1] + d[1], t[2] + d[2]]);
            let fn_ = self.objective(&tn, x);
            if fn_ >= f && fn_ <= f * (1.0 + 8.0 * f64::EPSILON) {
                let ln = local(self.v, &tn);
                let gn_ = ln.j.transpose() * (ln.p - x);
                let proj = |g: &Vector3<f64>, t: &[f64; 3]| {
                    let b = self.bound_set(t, g);
                    (0..3).filter(|&i| !b[i]).map(|i| g[i] * g[i]).sum::<f64>()
                };
                if proj(&gn_, &tn) < 0.25 * proj(&g, &t) {
                    accepted = Some((tn, fn_));
                }
            }
            for _ in 0..40 {
                if accepted.is_some() {
                    break;
                }
                let tn = self.clamp([
                    t[0] + alpha * d[0],
                    t[1] + alpha * d[1],
                    t[2] + alpha * d[2],
                ]);
                let fn_ = self.objective(&tn, x);
                if fn_ < f {
                    accepted = Some((tn, fn_));
                    break;
                }
                alpha *= 0.5;
            }
            let Some((tn, fn_)) = accepted else {
                break; // no descent left at working precision: stationary
            };
            let moved = (0..3).map(|i| (tn[i] - t[i]).abs()).fold(0.0, f64::max);
            t = tn;
            f = fn_;
            if moved < 1e-15 {
                break;
            }
        }
        (t, f)
    }

    /// Full Newton steps from a converged `t` while they shrink the projected gradient
    /// (and keep `f` within round-off): the result is then the stationary point to working
    /// precision, whichever start found it, which keeps it a smooth function of `X`.
    fn polish(&self, x: &Vector3<f64>, mut t: [f64; 3], mut f: f64) -> [f64; 3] {
        let grad = |t: &[f64; 3]| {
            let l = local(self.v, t);
            let r = l.p - x;
            let g = l.j.transpose() * r;
            let b = self.bound_set(t, &g);
            let norm: f64 = (0..3).filter(|&i| !b[i]).map(|i| g[i] * g[i]).sum();
            (l, r, g, b, norm)
        };
        let (mut l, mut r, mut g, mut b, mut norm) = grad(&t);
        for _ in 0..8 {
            if norm == 0.0 {
                break;
            }
            let gn = l.j.transpose() * l.j;
            let mut h = gn;
            for i in 0..3 {
                for k in 0..3 {
                    h[(i, k)] += r.dot(&l.d2[i][k]);
                }
            }
            let d = Self::step(&h, &gn, &g, &b);
            let tn = self.clamp([t[0] + d[0], t[1] + d[1], t[2] + d[2]]);
            let fn_ = self.objective(&tn, x);
            let next = grad(&tn);
            if !(next.4 < norm && fn_ <= f * (1.0 + 1e-10) + f64::MIN_POSITIVE) {
                break;
            }
            t = tn;
            f = fn_;
            (l, r, g, b, norm) = next;
        }
        t
    }

    /// Projects `x`.
    pub fn project(&self, x: [f64; 3]) -> Projected {
        let xv = Vector3::from(x);
        // The nearest seeds (ties broken by index: deterministic).
        let mut near: Vec<(f64, usize)> = Vec::with_capacity(MORE_SEEDS + 1);
        for (i, (_, p)) in self.seeds.iter().enumerate() {
            let d = (p[0] - x[0]).powi(2) + (p[1] - x[1]).powi(2) + (p[2] - x[2]).powi(2);
            if near.len() < MORE_SEEDS || d < near[near.len() - 1].0 {
                let at = near.partition_point(|&(e, _)| e <= d);
                near.insert(at, (d, i));
                near.truncate(MORE_SEEDS);
            }
        }
        let mut result: Option<([f64; 3], f64)> = None;
        let exact = (1e-12 * self.size()).powi(2);
        for (n, &(_, i)) in near.iter().enumerate() {
            // The nearest seeds always; more only while no start has reached the point
            // (folds of a fitted volume can trap Newton in a local minimum).
            if n >= SEEDS && result.is_some_and(|(_, f)| 2.0 * f <= exact) {
                break;
            }
            let (t, f) = self.newton(&xv, self.seeds[i].0);
            // Starts that reach the same minimum differ in f by round-off only: the
            // earlier (nearer) one is kept, and polished below.
            if result.is_none_or(|(_, fb)| f < fb * (1.0 - 1e-9)) {
                result = Some((t, f));
            }
        }
        let (t, f) = result.expect("a volume has at least one seed");
        let t = self.polish(&xv, t, f);
        let l = local(self.v, &t);
        let g = l.j.transpose() * (l.p - xv);
        Projected {
            t,
            point: [l.p[0], l.p[1], l.p[2]],
            distance: (l.p - xv).norm(),
            at_bound: self.bound_set(&t, &g),
        }
    }

    /// The diagonal of the control points' bounding box.
    pub fn size(&self) -> f64 {
        self.v
            .control_bounds()
            .iter()
            .map(|(a, b)| (b - a) * (b - a))
            .sum::<f64>()
            .sqrt()
    }
}

/// The `geometry.project` operator: `(control_points [n_u, n_v, n_w, 3], points [n, 3])
/// -> parametric coordinates [n, 3]`.
#[derive(Clone, Debug)]
pub struct Project {
    template: Arc<BSpline>,
    max_relative_distance: f64,
}

/// Per point: `t`, `r`, `J`, and `H_FF⁻¹` (zero rows and columns on bound coordinates).
struct SavedPoint {
    t: [f64; 3],
    r: Vector3<f64>,
    j: Matrix3<f64>,
    hinv: Matrix3<f64>,
}

const NAME: &str = "geometry.project";

impl Project {
    /// Projects onto volumes with the bases of `template` (its control points are the
    /// operator's first input).
    pub fn new(template: Arc<BSpline>, max_relative_distance: f64) -> Result<Self, OpError> {
        if max_relative_distance.is_nan() || max_relative_distance <= 0.0 {
            return Err(OpError::invalid(
                NAME,
                format!("`max_relative_distance` must be positive, got {max_relative_distance}"),
            ));
        }
        Ok(Project {
            template,
            max_relative_distance,
        })
    }

    fn volume(&self, cp: &Tensor) -> Result<BSpline, OpError> {
        BSpline::new(self.template.bases().to_vec(), 3, cp.data().to_vec()).map_err(|e| e.at(NAME))
    }

    /// `(dG/dC) dC` for one point, the bracket of the jvp formula:
    /// `sum_a [∂N_a (r · dC_a) + N_a (Jᵀ dC_a)]`.
    fn dg_dc(v: &BSpline, s: &SavedPoint, dc: &[f64]) -> Vector3<f64> {
        let mut out = Vector3::zeros();
        for_each_term(v, &s.t, |idx, d| {
            let dca = Vector3::new(dc[3 * idx], dc[3 * idx + 1], dc[3 * idx + 2]);
            let rd = s.r.dot(&dca);
            for i in 0..3 {
                out[i] += d[1 + i] * rd + d[0] * s.j.column(i).dot(&dca);
            }
        });
        out
    }

    /// `C̄_a -= (sum_i λ_i ∂_i N_a) r + N_a (J λ)` for one point.
    fn add_cbar(v: &BSpline, s: &SavedPoint, lambda: &Vector3<f64>, cbar: &mut [f64]) {
        let jl = s.j * lambda;
        for_each_term(v, &s.t, |idx, d| {
            let dl = lambda[0] * d[1] + lambda[1] * d[2] + lambda[2] * d[3];
            for q in 0..3 {
                cbar[3 * idx + q] -= dl * s.r[q] + d[0] * jl[q];
            }
        });
    }
}

impl Operator for Project {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(NAME, inputs, 2)?;
        let want = cp_shape(&self.template);
        if inputs[0] != &want {
            return Err(OpError::shape(
                NAME,
                inputs,
                format!("the control points must have shape {want}"),
            ));
        }
        let d = inputs[1].dims();
        if d.len() != 2 || d[1] != 3 {
            return Err(OpError::shape(
                NAME,
                inputs,
                "the points must have shape [n, 3]",
            ));
        }
        Ok(vec![inputs[1].clone()])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let v = self.volume(inputs[0])?;
        let pr = Projector::new(&v).map_err(|e| e.at(NAME))?;
        let limit = self.max_relative_distance * pr.size();
        let x = inputs[1].data();
        let results: Vec<Projected> = x
            .par_chunks(3)
            .map(|p| pr.project([p[0], p[1], p[2]]))
            .collect();
        for (i, r) in results.iter().enumerate() {
            if r.distance.is_nan() || r.distance > limit {
                return Err(OpError::invalid(
                    NAME,
                    format!(
                        "point {i} at ({:.6e}, {:.6e}, {:.6e}) lies {:.3e} from the volume (nearest point ({:.6e}, {:.6e}, {:.6e}) at (u, v, w) = ({:.6}, {:.6}, {:.6})), more than max_relative_distance = {} times the size {:.3e}",
                        x[3 * i],
                        x[3 * i + 1],
                        x[3 * i + 2],
                        r.distance,
                        r.point[0],
                        r.point[1],
                        r.point[2],
                        r.t[0],
                        r.t[1],
                        r.t[2],
                        self.max_relative_distance,
                        pr.size()
                    ),
                ));
            }
            outputs[0].data_mut()[3 * i..3 * i + 3].copy_from_slice(&r.t);
        }
        if !save {
            return Ok(None);
        }
        let mut saved = Vec::with_capacity(results.len());
        for (i, r) in results.iter().enumerate() {
            let l = local(&v, &r.t);
            let xv = Vector3::new(x[3 * i], x[3 * i + 1], x[3 * i + 2]);
            let res = l.p - xv;
            let mut h = l.j.transpose() * l.j;
            for a in 0..3 {
                for b in 0..3 {
                    h[(a, b)] += res.dot(&l.d2[a][b]);
                }
            }
            let mut hr = h;
            for a in 0..3 {
                if r.at_bound[a] {
                    for b in 0..3 {
                        hr[(a, b)] = 0.0;
                        hr[(b, a)] = 0.0;
                    }
                    hr[(a, a)] = 1.0;
                }
            }
            let Some(mut hinv) = hr.try_inverse() else {
                return Err(OpError::numerical(
                    NAME,
                    format!(
                        "the projection of point {i} is degenerate (singular Hessian): its derivative is undefined"
                    ),
                ));
            };
            for a in 0..3 {
                if r.at_bound[a] {
                    for b in 0..3 {
                        hinv[(a, b)] = 0.0;
                        hinv[(b, a)] = 0.0;
                    }
                }
            }
            saved.push(SavedPoint {
                t: r.t,
                r: res,
                j: l.j,
                hinv,
            });
        }
        Ok(Some(Box::new(saved)))
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cotangents: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let saved = args.saved::<Vec<SavedPoint>>()?;
        let tbar = cotangents[0].data();
        let mut cbar = wanted[0].then(|| args.zeros(args.input_shape(0)));
        let mut xbar = wanted[1].then(|| args.zeros(args.input_shape(1)));
        for (i, s) in saved.iter().enumerate() {
            let lambda = s.hinv * Vector3::new(tbar[3 * i], tbar[3 * i + 1], tbar[3 * i + 2]);
            if let Some(xb) = xbar.as_mut() {
                let jl = s.j * lambda;
                xb.data_mut()[3 * i..3 * i + 3].copy_from_slice(jl.as_slice());
            }
            if let Some(cb) = cbar.as_mut() {
                Self::add_cbar(&self.template, s, &lambda, cb.data_mut());
            }
        }
        Ok(InputCotangents::from_iter([cbar, xbar]))
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tangents: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let saved = args.saved::<Vec<SavedPoint>>()?;
        let mut out = args.zeros(args.output_shape(0));
        for (i, s) in saved.iter().enumerate() {
            let mut rhs = Vector3::zeros();
            if let Some(dx) = tangents[1] {
                let d = &dx.data()[3 * i..3 * i + 3];
                rhs += s.j.transpose() * Vector3::new(d[0], d[1], d[2]);
            }
            if let Some(dc) = tangents[0] {
                rhs -= Self::dg_dc(&self.template, s, dc.data());
            }
            let dt = s.hinv * rhs;
            out.data_mut()[3 * i..3 * i + 3].copy_from_slice(dt.as_slice());
        }
        Ok(OutputTangents::from_iter([out]))
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

pub(crate) fn register(r: &mut Registry) {
    r.register(OpInfo::new(
        NAME,
        "parametric coordinates [n, 3] of points [n, 3] projected onto a volume (Newton, clamped to the unit cube)",
        Arity::Fixed(vec!["control_points", "points"]),
        vec![
            volume_spec(),
            AttrSpec::optional("max_relative_distance", AttrKind::Float, Attr::Float(0.01)),
        ],
        |a| {
            let v = volume_attr(NAME, a)?;
            Ok(Arc::new(Project::new(v, a.float(NAME, "max_relative_distance")?)?)
                as Arc<dyn Operator>)
        },
    ))
    .expect("geometry names are unique");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{baseline_path, control_points, load_volume};
    use eel_runtime::check::Rng;
    use eel_runtime::{CheckOptions, check_operator};

    #[test]
    fn projection_then_evaluation_returns_the_point() {
        let v = load_volume(&baseline_path()).unwrap();
        let pr = Projector::new(&v).unwrap();
        let mut rng = Rng::new(31);
        let mut worst_t: f64 = 0.0;
        let mut worst_x: f64 = 0.0;
        for _ in 0..400 {
            let t = [
                rng.uniform(0.0, 1.0),
                rng.uniform(0.0, 1.0),
                rng.uniform(0.0, 1.0),
            ];
            let x = v.evaluate(&t);
            let r = pr.project([x[0], x[1], x[2]]);
            let back = v.evaluate(&r.t);
            for c in 0..3 {
                worst_x = worst_x.max((back[c] - x[c]).abs());
                // The volume fitted to the CAD model folds over itself within a few
                // percent of u from the tail and the nose (two parametric points for one
                // physical point there); elsewhere the parametric point comes back too.
                if t[0] > 0.05 && t[0] < 0.95 {
                    worst_t = worst_t.max((r.t[c] - t[c]).abs());
                }
            }
        }
        eprintln!(
            "projection: |P(project(X)) - X| {worst_x:.1e}, |project(P(t)) - t| {worst_t:.1e}"
        );
        assert!(worst_x < 1e-14, "|P(project(X)) - X| = {worst_x:e}");
        assert!(worst_t < 1e-10, "|project(P(t)) - t| = {worst_t:e}");
    }

    #[test]
    fn points_outside_project_to_the_boundary_and_far_points_are_errors() {
        let v = load_volume(&baseline_path()).unwrap();
        let pr = Projector::new(&v).unwrap();
        // Above the top at the middle of the body: the top face (v = 1), t clamped.
        let r = pr.project([0.0, 0.05, 0.0]);
        assert_eq!(r.t[1], 1.0);
        assert!(r.at_bound[1] && !r.at_bound[0] && !r.at_bound[2]);
        let l = local(&v, &r.t);
        // The residual is normal to the surface: orthogonal to dP/du and dP/dw.
        let res = l.p - Vector3::new(0.0, 0.05, 0.0);
        assert!(res.dot(&l.j.column(0)).abs() < 1e-14);
        assert!(res.dot(&l.j.column(2)).abs() < 1e-14);
        // Beyond the nose: u = 1.
        let r = pr.project([0.4, 0.0, 0.0]);
        assert_eq!(r.t[0], 1.0);

        let op = Project::new(v.clone(), 0.01).unwrap();
        let mut out = [Tensor::zeros([1, 3])];
        let far = Tensor::new([1, 3], vec![1.0, 0.0, 0.0]).unwrap();
        let e = op
            .forward(&[&control_points(&v), &far], &mut out, false)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(
                "geometry.project: point 0 at (1.000000e0, 0.000000e0, 0.000000e0) lies 7.2"
            ),
            "{e}"
        );
        assert!(e.contains("at (u, v, w) = (1.000000,"), "{e}");
    }

    #[test]
    fn projection_derivatives_inside_and_on_the_boundary() {
        let v = load_volume(&baseline_path()).unwrap();
        // A coarse volume keeps the finite-difference check over every control point cheap.
        let mut rng = Rng::new(37);
        let coarse = {
            use crate::geometry::Basis;
            let b = [
                Basis::uniform(2, 5).unwrap(),
                Basis::uniform(2, 4).unwrap(),
                Basis::uniform(3, 4).unwrap(),
            ];
            let mut cp = Vec::new();
            for i in 0..5 {
                for j in 0..4 {
                    for k in 0..4 {
                        let g = [i as f64 / 4.0, j as f64 / 3.0, k as f64 / 3.0];
                        cp.push(g[0] + 0.05 * rng.uniform(-1.0, 1.0));
                        cp.push(0.5 * g[1] + 0.3 * g[0] * g[0] + 0.05 * rng.uniform(-1.0, 1.0));
                        cp.push(0.4 * g[2] + 0.1 * g[1] + 0.05 * rng.uniform(-1.0, 1.0));
                    }
                }
            }
            Arc::new(BSpline::new(b.to_vec(), 3, cp).unwrap())
        };
        let op = Arc::new(Project::new(coarse.clone(), 0.5).unwrap());
        // Two interior points and two outside (one near a face, one near an edge).
        let pts = Tensor::new(
            [4, 3],
            vec![
                0.41, 0.22, 0.18, //
                0.72, 0.35, 0.31, //
                0.55, 0.72, 0.2, //
                1.1, 0.7, -0.05,
            ],
        )
        .unwrap();
        let mut out = [Tensor::zeros([4, 3])];
        op.forward(&[&control_points(&coarse), &pts], &mut out, false)
            .unwrap();
        let t = out[0].data();
        assert!(t[..6].iter().all(|&x| x > 0.0 && x < 1.0), "{t:?}");
        assert!(t[6..].iter().any(|&x| x == 0.0 || x == 1.0), "{t:?}");
        let rep = check_operator(
            op,
            &[control_points(&coarse), pts],
            &CheckOptions::default(),
        )
        .unwrap();
        eprintln!("{rep}");
        rep.verify_both_modes(1e-6, 1e-12).unwrap();
        let _ = v;
    }
}
