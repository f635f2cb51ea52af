//! The source–doublet panel solver (steady and unsteady, Dirichlet formulation) and its
//! exact adjoint. The equations are in `docs/stdlib-panel.md` and in the module docs of
//! [`crate::panel`]; this file holds the implementation.
//!
//! Forward, per time step `n`: panel geometry and source strengths from the nodes
//! (generic code, [`Real`]); the wake lines from the trailing-edge history; the dense
//! system `M μ = r` assembled row by row in parallel (each row independently, so the
//! result does not depend on the thread count); one LU (`faer`); post-processing
//! (surface velocity, unsteady Bernoulli, Thwaites friction, forces).
//!
//! Reverse, steps in reverse order: the O(N) parts are re-run on the tape ([`Var`]); the
//! LU of every step is kept by the forward solve if all of them fit in
//! [`Config::lu_budget`], otherwise the matrix and its LU are recomputed (then nothing of
//! size N² is kept between steps, only the doublet strengths of every step); `λ = M⁻ᵀ μ̄`; then one pass over all panel pairs,
//! column blocks in parallel, contracts `λ` with the hand-written kernel derivatives.

use super::kernel::{self, Panel, PanelBar};
use super::real::{Real, Tape, V3, Var, add, cross, dot, norm, scale, sub, vals};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::lu::partial_pivoting::{factor as lu_factor, solve as lu_solve_imp};
use faer::perm::PermRef;
use faer::{Conj, Mat, MatRef, Par};
use rayon::prelude::*;
use std::f64::consts::PI;

/// Solver settings (the operator attributes).
#[derive(Clone, Debug, PartialEq)]
pub struct Config {
    /// The `i = 0` node row is a trailing edge with a Kutta condition and a wake.
    pub lifting: bool,
    /// Fluid density.
    pub rho: f64,
    /// Kinematic viscosity.
    pub nu: f64,
    /// Far-field distance in panel diameters (`<= 0`: exact formulas everywhere).
    pub far: f64,
    /// Most wake rows kept (`0`: all).
    pub wake_rows: usize,
    /// Length of the newest wake row as a fraction of `U dt`.
    pub first_wake: f64,
    /// Steady mode: one wake row of this length, no `dμ/dt`.
    pub steady_wake: Option<f64>,
    /// Thwaites skin friction on.
    pub friction: bool,
    /// Dynamic pressure of the friction force from `|V_kin|` (PHYSICS.md §4 as written)
    /// instead of the edge velocity `U_e = |Q|` (the default).
    pub friction_kinematic: bool,
    /// Width of the blend of the panels of a strip taken as its stagnation point, as a
    /// fraction of the strip's fastest edge velocity: panels within it of the slowest
    /// share the role with smoothly vanishing weights (`0`: the slowest panel alone,
    /// which makes the friction jump when two panels trade places).
    pub stagnation_blend: f64,
    /// The stagnation point of every strip is fixed at the nose, the middle of the around
    /// index (between panels `n/2 - 1` and `n/2` for even `n`, panel `n/2` for odd `n`),
    /// and Thwaites' method marches from it both ways, as the paper authors' code does
    /// (PHYSICS.md §8). No switching, so the friction is smooth in the geometry; but
    /// the marches no longer start where the flow divides once the body undulates.
    pub stagnation_nose: bool,
    /// Steps averaged for the mean outputs (the last ones).
    pub average_steps: usize,
    /// Reference point of the moments.
    pub moment_ref: [f64; 3],
    /// Order of the backward difference for `dμ/dt`: 1 (`(μ_n - μ_{n-1})/dt`) or 2
    /// (`(3μ_n - 4μ_{n-1} + μ_{n-2})/(2dt)`, first order at the second step).
    pub dmu_order: u8,
    /// Memory (bytes) the forward solve may use to keep every step's LU factorization for
    /// the adjoint (kept only if all steps fit; otherwise the adjoint recomputes them).
    pub lu_budget: usize,
}

/// The inputs of one solve. `nodes` and `vel` are `[steps, n_around + 1, n_along, 3]`.
#[derive(Clone, Copy, Debug)]
pub struct Problem<'a> {
    /// Panels around.
    pub ni: usize,
    /// Nodes along.
    pub nj: usize,
    /// Time steps.
    pub steps: usize,
    /// Node positions per step (body frame moving with the swim speed).
    pub nodes: &'a [f64],
    /// Node velocities per step (deformation velocity in that frame).
    pub vel: &'a [f64],
    /// Swim speed `U` (the body moves toward `+x`; the free stream is `-U x̂`).
    pub speed: f64,
    /// Time step.
    pub dt: f64,
    /// Scale of the pressure force.
    pub f_inv: f64,
    /// Scale of the friction force.
    pub f_fric: f64,
}

impl Problem<'_> {
    fn n_panels(&self) -> usize {
        self.ni * (self.nj - 1)
    }
    fn stride(&self) -> usize {
        (self.ni + 1) * self.nj * 3
    }
}

/// The wake of one step: node lines `[rows + 1][n_along]` and strengths `[rows][n_along - 1]`.
pub type WakeSnapshot = (Vec<Vec<[f64; 3]>>, Vec<Vec<f64>>);

/// Centroid, unit normal, area and the two tangent axes of a quad.
type QuadGeo<T> = (V3<T>, V3<T>, T, V3<T>, V3<T>);

/// Per column block of the reverse pass: panel cotangents, strength cotangents, and
/// the cotangents of every collocation point.
type BlockBars = (Vec<PanelBar>, Vec<f64>, Vec<[f64; 3]>);

/// The forward results.
#[derive(Clone, Debug, Default)]
pub struct Solution {
    /// Net force per step.
    pub force: Vec<[f64; 3]>,
    /// Net moment per step.
    pub moment: Vec<[f64; 3]>,
    /// Scaled pressure force per step.
    pub pressure: Vec<[f64; 3]>,
    /// Scaled friction force per step.
    pub friction: Vec<[f64; 3]>,
    /// Doublet strengths per step.
    pub mu: Vec<Vec<f64>>,
    /// Source strengths per step.
    pub sigma: Vec<Vec<f64>>,
    /// Pressure coefficients per step (`(p - p∞) / (½ ρ |V_kin|²)`).
    pub cp: Vec<Vec<f64>>,
    /// Wake node lines per step (`[rows + 1][n_along]`) and wake strengths per row.
    pub wake: Vec<WakeSnapshot>,
    /// LU factorizations per step (only when asked for and within `lu_budget`).
    pub lu: Vec<Lu>,
}

/// Cotangents of the per-step outputs.
#[derive(Clone, Debug, Default)]
pub struct OutputBars {
    /// Of the net force per step.
    pub force: Vec<[f64; 3]>,
    /// Of the net moment per step.
    pub moment: Vec<[f64; 3]>,
    /// Of the scaled pressure force per step.
    pub pressure: Vec<[f64; 3]>,
    /// Of the scaled friction force per step.
    pub friction: Vec<[f64; 3]>,
}

/// Cotangents of the inputs.
#[derive(Clone, Debug, Default)]
pub struct Gradient {
    /// Of the nodes.
    pub nodes: Vec<f64>,
    /// Of the node velocities.
    pub vel: Vec<f64>,
    /// Of the speed.
    pub speed: f64,
    /// Of the time step.
    pub dt: f64,
    /// Of the pressure scale.
    pub f_inv: f64,
    /// Of the friction scale.
    pub f_fric: f64,
}

/// Geometry and kinematics of one panel.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Geo<T> {
    pub r: [V3<T>; 4],
    pub c: V3<T>,
    pub n: V3<T>,
    pub area: T,
    pub l: V3<T>,
    pub m: V3<T>,
    pub vkin: V3<T>,
    pub sigma: T,
}

fn zero<T: Real>() -> T {
    T::cst(0.0)
}

/// Centroid, unit normal, area and tangent axes of a quad.
fn quad<T: Real>(r: [V3<T>; 4]) -> Result<QuadGeo<T>, String> {
    let d1 = sub(r[2], r[0]);
    let d2 = sub(r[3], r[1]);
    let av = scale(cross(d1, d2), T::cst(0.5));
    let area = norm(av);
    let scale_len = norm(d1).val().max(norm(d2).val());
    if area.val().is_nan() || area.val() <= 1e-14 * scale_len * scale_len {
        return Err(format!(
            "degenerate panel (area {:e}) with vertices {:?}",
            area.val(),
            r.map(vals)
        ));
    }
    let n = scale(av, T::cst(1.0) / area);
    let c = scale(add(add(r[0], r[1]), add(r[2], r[3])), T::cst(0.25));
    let e = scale(sub(add(r[1], r[2]), add(r[0], r[3])), T::cst(0.5));
    let et = sub(e, scale(n, dot(e, n)));
    let le = norm(et);
    if le.val().is_nan() || le.val() <= 0.0 {
        return Err("panel without an around direction".into());
    }
    let l = scale(et, T::cst(1.0) / le);
    let m = cross(n, l);
    Ok((c, n, area, l, m))
}

fn node<T: Real>(x: &[T], nj: usize, i: usize, j: usize) -> V3<T> {
    let k = (i * nj + j) * 3;
    [x[k], x[k + 1], x[k + 2]]
}

/// Panel geometry, kinematic velocity `V_kin = -(U x̂ + v)` and source strength
/// `σ = -n·V_kin` of every body panel (panel `(i, j)` is `i * (nj - 1) + j`).
pub(crate) fn body<T: Real>(
    ni: usize,
    nj: usize,
    x: &[T],
    v: &[T],
    u: T,
) -> Result<Vec<Geo<T>>, String> {
    let mut out = Vec::with_capacity(ni * (nj - 1));
    for i in 0..ni {
        for j in 0..nj - 1 {
            let r = [
                node(x, nj, i, j),
                node(x, nj, i + 1, j),
                node(x, nj, i + 1, j + 1),
                node(x, nj, i, j + 1),
            ];
            let (c, n, area, l, m) =
                quad(r).map_err(|e| format!("body panel (i = {i}, j = {j}): {e}"))?;
            let vs = [
                node(v, nj, i, j),
                node(v, nj, i + 1, j),
                node(v, nj, i + 1, j + 1),
                node(v, nj, i, j + 1),
            ];
            let vm = scale(add(add(vs[0], vs[1]), add(vs[2], vs[3])), T::cst(0.25));
            let vkin = [-(u + vm[0]), -vm[1], -vm[2]];
            let sigma = -dot(n, vkin);
            out.push(Geo {
                r,
                c,
                n,
                area,
                l,
                m,
                vkin,
                sigma,
            });
        }
    }
    Ok(out)
}

/// Wake panels between consecutive lines (`[rows + 1][nj]`), row-major (row, strip).
fn wake_panels<T: Real>(lines: &[Vec<V3<T>>]) -> Result<Vec<Geo<T>>, String> {
    let mut out = Vec::new();
    for k in 0..lines.len().saturating_sub(1) {
        for j in 0..lines[k].len() - 1 {
            let r = [
                lines[k][j],
                lines[k + 1][j],
                lines[k + 1][j + 1],
                lines[k][j + 1],
            ];
            // A strip behind a trailing-edge segment of zero length (the robot's
            // collapsed cap rows) has panels of exactly zero area: they shed nothing
            // (kernel::Regime::Null) and stay degenerate as long as the segment does.
            let te = sub(lines[0][j + 1], lines[0][j]);
            if [te[0].val(), te[1].val(), te[2].val()] == [0.0; 3] {
                out.push(Geo {
                    r,
                    c: scale(add(add(r[0], r[1]), add(r[2], r[3])), T::cst(0.25)),
                    n: [zero(); 3],
                    area: zero(),
                    l: [zero(); 3],
                    m: [zero(); 3],
                    vkin: [zero(); 3],
                    sigma: zero(),
                });
                continue;
            }
            let (c, n, area, l, m) =
                quad(r).map_err(|e| format!("wake panel (row {k}, strip {j}): {e}"))?;
            out.push(Geo {
                r,
                c,
                n,
                area,
                l,
                m,
                vkin: [zero(); 3],
                sigma: zero(),
            });
        }
    }
    Ok(out)
}

/// Number of wake rows at step `n`.
fn wake_rows(cfg: &Config, n: usize) -> usize {
    if cfg.steady_wake.is_some() {
        1
    } else if cfg.wake_rows > 0 {
        (n + 1).min(cfg.wake_rows)
    } else {
        n + 1
    }
}

/// Wake lines at step `n` from the trailing-edge lines `te(m)` of steps `m <= n`:
/// line 0 is `T(n)`; line `k >= 1` is `T(n - k + 1) - (k - 1 + f) U dt x̂`
/// (steady: one line `T(n) - L x̂`).
fn wake_lines<T: Real>(
    cfg: &Config,
    n: usize,
    te: &dyn Fn(usize) -> Vec<V3<T>>,
    u: T,
    dt: T,
) -> Vec<Vec<V3<T>>> {
    let rows = wake_rows(cfg, n);
    let mut lines = vec![te(n)];
    for k in 1..=rows {
        let (base, shift) = match cfg.steady_wake {
            Some(len) => (te(n), T::cst(len)),
            None => (te(n + 1 - k), u * dt * (k as f64 - 1.0 + cfg.first_wake)),
        };
        lines.push(base.iter().map(|p| [p[0] - shift, p[1], p[2]]).collect());
    }
    lines
}

/// Trailing-edge line of a node array: `T_j = (X[0, j] + X[ni, j]) / 2`.
fn te_line<T: Real>(ni: usize, nj: usize, x: &[T]) -> Vec<V3<T>> {
    (0..nj)
        .map(|j| scale(add(node(x, nj, 0, j), node(x, nj, ni, j)), T::cst(0.5)))
        .collect()
}

fn to_kernel<T: Real>(g: &Geo<T>) -> Panel {
    let r = g.r.map(vals);
    let d1 = kernel_sub(r[2], r[0]);
    let d2 = kernel_sub(r[3], r[1]);
    Panel {
        r,
        c: vals(g.c),
        n: vals(g.n),
        area: g.area.val(),
        diam: norm(d1).max(norm(d2)),
    }
}

fn kernel_sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Thwaites' method along one strip: `x[0] = 0` and `ue[0]` at the start (0 at a
/// stagnation point), then the stations. Returns `(θ, C_f)` at stations `1..`.
///
/// `θ² = 0.45 ν / U_e⁶ ∫ U_e⁵ dx` (exact for `U_e` linear between stations),
/// `λ = θ² U_e'/ν` (clamped at the separation value -0.09), `l(λ)` from PHYSICS.md §4,
/// `C_f = 2 ν l⁺ / (U_e θ)` with the smooth positive part `l⁺ = (l + sqrt(l² + 1e-8))/2`.
pub fn thwaites<T: Real>(x: &[T], ue: &[T], nu: f64) -> Vec<(T, T)> {
    let m = x.len();
    let mut out = Vec::with_capacity(m.saturating_sub(1));
    let mut integral = zero::<T>();
    for q in 1..m {
        let (a, b) = (ue[q - 1], ue[q]);
        let dx = x[q] - x[q - 1];
        let (a2, b2) = (a * a, b * b);
        let poly =
            a2 * a2 * a + a2 * a2 * b + a2 * a * b2 + a2 * b2 * b + a * b2 * b2 + b2 * b2 * b;
        integral = integral + dx * poly / 6.0;
        let theta2 = integral * (0.45 * nu) / b.powi(6);
        let dudx = if q + 1 < m {
            (ue[q + 1] - ue[q - 1]) / (x[q + 1] - x[q - 1])
        } else {
            (ue[q] - ue[q - 1]) / (x[q] - x[q - 1])
        };
        let mut lam = theta2 * dudx / nu;
        if lam.val() < -0.09 {
            lam = T::cst(-0.09);
        }
        let l = if lam.val() >= 0.0 {
            lam * 1.57 - lam * lam * 1.8 + 0.22
        } else {
            lam * 1.402 + lam * 0.018 / (lam + 0.107) + 0.22
        };
        let lp = (l + (l * l + 1e-8).sqrt()) * 0.5;
        let theta = theta2.sqrt();
        out.push((theta, lp * (2.0 * nu) / (b * theta)));
    }
    out
}

/// Friction forces of the panels of strip `j` (indexed by the around index) with the
/// stagnation point at panel `s`: Thwaites marches from it toward both ends; the
/// stagnation panel itself gets none.
#[allow(clippy::too_many_arguments)]
fn friction_strip<T: Real>(
    ni: usize,
    j: usize,
    s: usize,
    geo: &[Geo<T>],
    q: &[V3<T>],
    ue: &[T],
    cfg: &Config,
    rho: f64,
    idx: impl Fn(usize, usize) -> usize,
) -> Vec<V3<T>> {
    let up: Vec<usize> = (s + 1..ni).collect();
    let down: Vec<usize> = (0..s).rev().collect();
    let start = geo[idx(s, j)].c;
    friction_marches(ni, j, start, [up, down], geo, q, ue, cfg, rho, idx)
}

/// The friction of strip `j` when its stagnation point is fixed at the nose (the middle
/// of the around index): between the centroids of panels `ni/2 - 1` and `ni/2` for even
/// `ni` (both get friction), at panel `ni/2` for odd `ni` (it gets none).
fn friction_strip_nose<T: Real>(
    ni: usize,
    j: usize,
    geo: &[Geo<T>],
    q: &[V3<T>],
    ue: &[T],
    cfg: &Config,
    rho: f64,
    idx: impl Fn(usize, usize) -> usize,
) -> Vec<V3<T>> {
    if ni % 2 == 1 || ni < 2 {
        return friction_strip(ni, j, ni / 2, geo, q, ue, cfg, rho, idx);
    }
    let h = ni / 2;
    let start = scale(add(geo[idx(h - 1, j)].c, geo[idx(h, j)].c), T::cst(0.5));
    let up: Vec<usize> = (h..ni).collect();
    let down: Vec<usize> = (0..h).rev().collect();
    friction_marches(ni, j, start, [up, down], geo, q, ue, cfg, rho, idx)
}

/// Thwaites marches of strip `j` from the stagnation point `start` along each branch of
/// panel indices (edge velocity 0 at `start`); the friction force of every panel.
#[allow(clippy::too_many_arguments)]
fn friction_marches<T: Real>(
    ni: usize,
    j: usize,
    start: V3<T>,
    branches: [Vec<usize>; 2],
    geo: &[Geo<T>],
    q: &[V3<T>],
    ue: &[T],
    cfg: &Config,
    rho: f64,
    idx: impl Fn(usize, usize) -> usize,
) -> Vec<V3<T>> {
    let mut out = vec![[zero::<T>(); 3]; ni];
    for branch in branches {
        if branch.is_empty() {
            continue;
        }
        let mut xs = vec![zero::<T>()];
        let mut us = vec![zero::<T>()];
        let mut prev = start;
        for &i in &branch {
            let c = geo[idx(i, j)].c;
            let last = xs[xs.len() - 1];
            xs.push(last + norm(sub(c, prev)));
            us.push(ue[i]);
            prev = c;
        }
        let res = thwaites(&xs, &us, cfg.nu);
        for (k, &i) in branch.iter().enumerate() {
            let p = idx(i, j);
            let (_, cf) = res[k];
            let u = us[k + 1];
            // tau = ½ ρ U_e² C_f (or ½ ρ |V_kin|² C_f) along Q / U_e.
            let q2 = if cfg.friction_kinematic {
                dot(geo[p].vkin, geo[p].vkin) / u
            } else {
                u
            };
            let tau_a = cf * q2 * (0.5 * rho) * geo[p].area;
            out[i] = scale(q[p], tau_a);
        }
    }
    out
}

/// Per-step results of the post-processing.
pub(crate) struct Post<T> {
    pub force: V3<T>,
    pub moment: V3<T>,
    pub pressure: V3<T>,
    pub friction: V3<T>,
    pub cp: Vec<f64>,
}

/// Surface velocity, pressure, friction and forces of one step.
pub(crate) fn post<T: Real>(
    ni: usize,
    nj: usize,
    cfg: &Config,
    geo: &[Geo<T>],
    mu: &[T],
    mu_prev: Option<&[T]>,
    mu_prev2: Option<&[T]>,
    dt: T,
    f_inv: T,
    f_fric: T,
) -> Result<Post<T>, String> {
    let npj = nj - 1;
    let np = geo.len();
    let idx = |i: usize, j: usize| i * npj + j;
    let mut q = Vec::with_capacity(np);
    let mut pres = Vec::with_capacity(np);
    let mut cp = Vec::with_capacity(np);
    let rho = cfg.rho;
    // Panel indices around (wrapping on a closed body) and along the span, if they exist.
    let around = |k: isize| -> Option<usize> {
        if (0..ni as isize).contains(&k) {
            Some(k as usize)
        } else if !cfg.lifting {
            Some(k.rem_euclid(ni as isize) as usize)
        } else {
            None
        }
    };
    let along = |k: isize| (0..npj as isize).contains(&k).then_some(k as usize);
    for i in 0..ni {
        for j in 0..npj {
            let p = idx(i, j);
            let g = &geo[p];
            // Neighbours across the four edges. A panel at the boundary of the sheet (the
            // trailing-edge columns of a lifting body, the first and last strips) has
            // fewer; there the diagonal neighbours join the least-squares fit, so that a
            // corner panel (two edge neighbours only: an exactly determined fit, singular
            // when the two lie in line, as at a collapsed tail tip) stays well posed.
            let (ii, jj) = (i as isize, j as isize);
            let mut nb: [Option<usize>; 8] = [None; 8];
            nb[0] = around(ii - 1).map(|a| idx(a, j));
            nb[1] = around(ii + 1).map(|a| idx(a, j));
            nb[2] = along(jj - 1).map(|b| idx(i, b));
            nb[3] = along(jj + 1).map(|b| idx(i, b));
            if nb[..4].iter().any(Option::is_none) {
                for (k, (da, db)) in [(-1, -1), (-1, 1), (1, -1), (1, 1)].into_iter().enumerate() {
                    if let (Some(a), Some(b)) = (around(ii + da), along(jj + db)) {
                        nb[4 + k] = Some(idx(a, b));
                    }
                }
            }
            let (mut sxx, mut sxy, mut syy, mut sxd, mut syd) = (
                zero::<T>(),
                zero::<T>(),
                zero::<T>(),
                zero::<T>(),
                zero::<T>(),
            );
            for k in nb.iter().flatten() {
                let e = sub(geo[*k].c, g.c);
                let x = dot(e, g.l);
                let y = dot(e, g.m);
                let w = T::cst(1.0) / (x * x + y * y);
                let d = mu[*k] - mu[p];
                sxx = sxx + w * x * x;
                sxy = sxy + w * x * y;
                syy = syy + w * y * y;
                sxd = sxd + w * x * d;
                syd = syd + w * y * d;
            }
            let det = sxx * syy - sxy * sxy;
            if det.val().is_nan() || det.val().abs() <= 1e-12 * (sxx.val() * syy.val()).abs() {
                return Err(format!(
                    "panel (i = {i}, j = {j}): the doublet gradient is undetermined (neighbours are collinear)"
                ));
            }
            let gl = (syy * sxd - sxy * syd) / det;
            let gm = (sxx * syd - sxy * sxd) / det;
            let vt = sub(g.vkin, scale(g.n, dot(g.vkin, g.n)));
            let qv = add(vt, add(scale(g.l, gl), scale(g.m, gm)));
            let dmudt = match (mu_prev, mu_prev2) {
                (Some(p1), Some(p2)) => (mu[p] * 3.0 - p1[p] * 4.0 + p2[p]) / (dt * 2.0),
                (Some(p1), None) => (mu[p] - p1[p]) / dt,
                _ => zero(),
            };
            let vk2 = dot(g.vkin, g.vkin);
            let pr = (vk2 * 0.5 - dot(qv, qv) * 0.5 - dmudt) * rho;
            cp.push(pr.val() / (0.5 * rho * vk2.val().max(1e-300)));
            q.push(qv);
            pres.push(pr);
        }
    }
    let mut fp = [zero::<T>(); 3];
    let mut ff = [zero::<T>(); 3];
    let mut mo = [zero::<T>(); 3];
    let rf = [
        T::cst(cfg.moment_ref[0]),
        T::cst(cfg.moment_ref[1]),
        T::cst(cfg.moment_ref[2]),
    ];
    let mut dfs: Vec<V3<T>> = Vec::with_capacity(np);
    for p in 0..np {
        let g = &geo[p];
        dfs.push(scale(g.n, -(pres[p] * g.area)));
    }
    let mut dff: Vec<V3<T>> = vec![[zero(); 3]; np];
    if cfg.friction {
        for j in 0..npj {
            let ue: Vec<T> = (0..ni).map(|i| norm(q[idx(i, j)])).collect();
            if cfg.stagnation_nose {
                let f = friction_strip_nose(ni, j, geo, &q, &ue, cfg, rho, idx);
                for (i, fi) in f.into_iter().enumerate() {
                    dff[idx(i, j)] = fi;
                }
                continue;
            }
            // Stagnation point: the slowest panel s, blended with every panel whose edge
            // velocity is within `stagnation_blend` of the strip's fastest one above the
            // slowest: weights φ_i = 1 - smoothstep((U_i - U_s)/ε), normalized. The
            // weights are continuous in the velocities, so the friction does not jump
            // when panels trade places (with ε = 0: the slowest panel alone).
            let mut s1 = 0;
            for i in 1..ni {
                if ue[i].val() < ue[s1].val() {
                    s1 = i;
                }
            }
            // ε follows the fastest panel's velocity (a value on the tape, so that the
            // weights' derivatives include its change).
            let mut fast = 0;
            for i in 1..ni {
                if ue[i].val() > ue[fast].val() {
                    fast = i;
                }
            }
            let eps = ue[fast] * cfg.stagnation_blend;
            let mut cands: Vec<(usize, T)> = vec![(s1, T::cst(1.0))];
            if eps.val() > 0.0 {
                for (i, u) in ue.iter().enumerate() {
                    if i != s1 && (*u - ue[s1]).val() < eps.val() {
                        let t = (*u - ue[s1]) / eps;
                        cands.push((i, T::cst(1.0) - t * t * (T::cst(3.0) - t * 2.0)));
                    }
                }
            }
            let total = cands.iter().fold(zero::<T>(), |a, (_, w)| a + *w);
            for (s, w) in &cands {
                let f = friction_strip(ni, j, *s, geo, &q, &ue, cfg, rho, idx);
                let wn = *w / total;
                for (i, fi) in f.into_iter().enumerate() {
                    let p = idx(i, j);
                    dff[p] = add(dff[p], scale(fi, wn));
                }
            }
        }
    }
    for p in 0..np {
        let d = add(scale(dfs[p], f_inv), scale(dff[p], f_fric));
        fp = add(fp, dfs[p]);
        ff = add(ff, dff[p]);
        mo = add(mo, cross(sub(geo[p].c, rf), d));
    }
    let pressure = scale(fp, f_inv);
    let friction = scale(ff, f_fric);
    Ok(Post {
        force: add(pressure, friction),
        moment: mo,
        pressure,
        friction,
        cp,
    })
}

/// A packed LU factorization with partial pivoting (`faer`), computed sequentially
/// (`Par::Seq`) so that its rounding, and with it every result, is the same for any
/// thread count (faer's default parallel LU splits its updates by the number of threads
/// of the pool). A fixed 2-task split (`Par::rayon(2)`) is deterministic too, but it was
/// slower on the 2-core development machine at every size up to 1260 panels.
#[derive(Clone, Debug)]
pub struct Lu {
    lu: Mat<f64>,
    fwd: Vec<usize>,
    bwd: Vec<usize>,
}

/// Factorizes the row-major `n x n` matrix `m`.
fn factor(m: &[f64], n: usize) -> Result<Lu, String> {
    let mut lu = MatRef::from_row_major_slice(m, n, n).to_owned();
    let mut fwd = vec![0usize; n];
    let mut bwd = vec![0usize; n];
    let par = Par::Seq;
    let mut buf = MemBuffer::new(lu_factor::lu_in_place_scratch::<usize, f64>(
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
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for i in 0..n {
        let p = lu[(i, i)].abs();
        lo = lo.min(p);
        hi = hi.max(p);
    }
    if lo.is_nan() || lo <= f64::EPSILON * n as f64 * hi || !hi.is_finite() {
        return Err(format!(
            "the {n}x{n} influence matrix is singular to working precision (pivot ratio {:.3e}); check the mesh",
            lo / hi
        ));
    }
    Ok(Lu { lu, fwd, bwd })
}

/// Solves `M x = rhs` (or `Mᵀ x = rhs`) in place with the factorization of `M`.
fn lu_solve(lu: &Lu, rhs: &mut [f64], transpose: bool) {
    let n = rhs.len();
    let mut m = Mat::from_fn(n, 1, |i, _| rhs[i]);
    let perm = PermRef::new_checked(&lu.fwd, &lu.bwd, n);
    let par = Par::Seq;
    let a = lu.lu.as_ref();
    if transpose {
        let mut buf =
            MemBuffer::new(lu_solve_imp::solve_transpose_in_place_scratch::<usize, f64>(n, 1, par));
        lu_solve_imp::solve_transpose_in_place_with_conj(
            a,
            a,
            perm,
            Conj::No,
            m.as_mut(),
            par,
            MemStack::new(&mut buf),
        );
    } else {
        let mut buf = MemBuffer::new(lu_solve_imp::solve_in_place_scratch::<usize, f64>(
            n, 1, par,
        ));
        lu_solve_imp::solve_in_place_with_conj(
            a,
            a,
            perm,
            Conj::No,
            m.as_mut(),
            par,
            MemStack::new(&mut buf),
        );
    }
    for i in 0..n {
        rhs[i] = m[(i, 0)];
    }
}

/// Index of the first (`i = 0`) and last (`i = ni - 1`) panel of strip `j`.
fn te_panels(ni: usize, nj: usize, j: usize) -> (usize, usize) {
    (j, (ni - 1) * (nj - 1) + j)
}

/// Assembles `M` (row-major) and `r` for `M μ = r`:
/// `M_ij = Ω_ij / 4π` plus the Kutta columns of wake row 0,
/// `r_i = Σ_j I_ij σ_j / 4π - Σ_{w, row >= 1} Ω_iw μ_w / 4π`.
fn assemble(
    ni: usize,
    nj: usize,
    cfg: &Config,
    body: &[Panel],
    sigma: &[f64],
    wake: &[Panel],
    mu_wake: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let np = body.len();
    let nstrip = nj - 1;
    let mut m = vec![0.0; np * np];
    let mut r = vec![0.0; np];
    let c4 = 1.0 / (4.0 * PI);
    m.par_chunks_mut(np)
        .zip(r.par_iter_mut())
        .enumerate()
        .for_each(|(i, (row, ri))| {
            let p = body[i].c;
            let mut acc = 0.0;
            for (j, pan) in body.iter().enumerate() {
                let reg = kernel::regime(p, pan, cfg.far, i == j);
                let (om, src) = kernel::influence(p, pan, reg, true);
                row[j] = om * c4;
                acc += src * sigma[j] * c4;
            }
            for (w, pan) in wake.iter().enumerate() {
                let reg = kernel::regime(p, pan, cfg.far, false);
                let (om, _) = kernel::influence(p, pan, reg, false);
                if w < nstrip {
                    let (first, last) = te_panels(ni, nj, w);
                    row[last] += om * c4;
                    row[first] -= om * c4;
                } else {
                    acc -= om * c4 * mu_wake[w];
                }
            }
            *ri = acc;
        });
    (m, r)
}

/// Wake strengths at step `n` (row 0: the current Kutta difference, unknown here, 0).
fn wake_strengths(ni: usize, nj: usize, n: usize, rows: usize, mu: &[Vec<f64>]) -> Vec<f64> {
    let nstrip = nj - 1;
    let mut out = vec![0.0; rows * nstrip];
    for k in 1..rows {
        for j in 0..nstrip {
            let (first, last) = te_panels(ni, nj, j);
            let h = &mu[n - k];
            out[k * nstrip + j] = h[last] - h[first];
        }
    }
    out
}

/// Validates the problem's sizes and values.
pub fn validate(p: &Problem<'_>) -> Result<(), String> {
    if p.ni < 3 || p.nj < 3 {
        return Err(format!(
            "the mesh needs at least 3 panels around and 3 nodes along, got {} and {}",
            p.ni, p.nj
        ));
    }
    if p.steps == 0 {
        return Err("no time steps".into());
    }
    let n = p.steps * p.stride();
    if p.nodes.len() != n || p.vel.len() != n {
        return Err(format!(
            "nodes and velocities must have {n} values, got {} and {}",
            p.nodes.len(),
            p.vel.len()
        ));
    }
    if let Some(k) = p.nodes.iter().chain(p.vel).position(|v| !v.is_finite()) {
        return Err(format!(
            "non-finite node coordinate or velocity at flat index {k}"
        ));
    }
    for (name, v) in [
        ("speed", p.speed),
        ("dt", p.dt),
        ("inviscid_scale", p.f_inv),
        ("friction_scale", p.f_fric),
    ] {
        if !v.is_finite() {
            return Err(format!("{name} must be finite, got {v}"));
        }
    }
    if p.dt <= 0.0 {
        return Err(format!("dt must be positive, got {}", p.dt));
    }
    Ok(())
}

/// Signed volume of a closed node grid (positive when the normals point outward).
pub fn volume(ni: usize, nj: usize, x: &[f64]) -> f64 {
    let mut v = 0.0;
    for i in 0..ni {
        for j in 0..nj - 1 {
            let r = [
                node(x, nj, i, j),
                node(x, nj, i + 1, j),
                node(x, nj, i + 1, j + 1),
                node(x, nj, i, j + 1),
            ];
            for (a, b, c) in [(0, 1, 2), (0, 2, 3)] {
                v += dot(r[a], cross(r[b], r[c])) / 6.0;
            }
        }
    }
    v
}

/// Runs the forward solve over all steps. `keep` stores σ, Cp and the wake for export;
/// `keep_lu` keeps the factorizations for the adjoint if they fit in `cfg.lu_budget`.
pub fn solve(cfg: &Config, p: &Problem<'_>, keep: bool, keep_lu: bool) -> Result<Solution, String> {
    validate(p)?;
    let npan = p.n_panels();
    let keep_lu = keep_lu
        && p.steps
            .saturating_mul(npan)
            .saturating_mul(npan)
            .saturating_mul(8)
            <= cfg.lu_budget;
    let (ni, nj) = (p.ni, p.nj);
    let stride = p.stride();
    let nstrip = nj - 1;
    let mut sol = Solution::default();
    for n in 0..p.steps {
        let x = &p.nodes[n * stride..(n + 1) * stride];
        let v = &p.vel[n * stride..(n + 1) * stride];
        if n == 0 && volume(ni, nj, x) <= 0.0 {
            return Err(
                "the mesh encloses a negative volume: its normals point inward (reverse the around direction)"
                    .into(),
            );
        }
        let geo = body::<f64>(ni, nj, x, v, p.speed).map_err(|e| format!("step {n}: {e}"))?;
        let kp: Vec<Panel> = geo.iter().map(to_kernel).collect();
        let sigma: Vec<f64> = geo.iter().map(|g| g.sigma).collect();
        let (kw, muw, lines) = if cfg.lifting {
            let te = |m: usize| te_line(ni, nj, &p.nodes[m * stride..(m + 1) * stride]);
            let lines = wake_lines::<f64>(cfg, n, &te, p.speed, p.dt);
            let wg = wake_panels(&lines).map_err(|e| format!("step {n}: {e}"))?;
            let rows = lines.len() - 1;
            let muw = wake_strengths(ni, nj, n, rows, &sol.mu);
            (wg.iter().map(to_kernel).collect::<Vec<_>>(), muw, lines)
        } else {
            (Vec::new(), Vec::new(), Vec::new())
        };
        let (m, mut mu) = assemble(ni, nj, cfg, &kp, &sigma, &kw, &muw);
        let lu = factor(&m, kp.len()).map_err(|e| format!("step {n}: {e}"))?;
        lu_solve(&lu, &mut mu, false);
        if let Some(k) = mu.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "step {n}: non-finite doublet strength at panel {k}"
            ));
        }
        let prev = if n > 0 && cfg.steady_wake.is_none() {
            Some(sol.mu[n - 1].as_slice())
        } else {
            None
        };
        let prev2 = if n > 1 && cfg.steady_wake.is_none() && cfg.dmu_order == 2 {
            Some(sol.mu[n - 2].as_slice())
        } else {
            None
        };
        let out = post::<f64>(ni, nj, cfg, &geo, &mu, prev, prev2, p.dt, p.f_inv, p.f_fric)
            .map_err(|e| format!("step {n}: {e}"))?;
        if out.force.iter().chain(&out.moment).any(|v| !v.is_finite()) {
            return Err(format!(
                "step {n}: non-finite force {:?} (a zero edge velocity in the friction model?)",
                out.force
            ));
        }
        sol.force.push(out.force);
        sol.moment.push(out.moment);
        sol.pressure.push(out.pressure);
        sol.friction.push(out.friction);
        if keep {
            let mut wmu = muw.clone();
            for j in 0..nstrip.min(wmu.len()) {
                let (first, last) = te_panels(ni, nj, j);
                wmu[j] = mu[last] - mu[first];
            }
            let rows = lines.len().saturating_sub(1);
            let strengths = (0..rows)
                .map(|k| wmu[k * nstrip..(k + 1) * nstrip].to_vec())
                .collect();
            sol.wake.push((lines.to_vec(), strengths));
            sol.sigma.push(sigma);
            sol.cp.push(out.cp);
        }
        sol.mu.push(mu);
        if keep_lu {
            sol.lu.push(lu);
        }
    }
    Ok(sol)
}

/// Block of columns handled by one task in the reverse pass (fixed, so the summation
/// order does not depend on the thread count).
const BLOCK: usize = 32;

/// The exact adjoint: input cotangents for the per-step output cotangents `bars`, given
/// the forward solution `sol` (only its doublet strengths are read).
pub fn adjoint(
    cfg: &Config,
    p: &Problem<'_>,
    sol: &Solution,
    bars: &OutputBars,
) -> Result<Gradient, String> {
    let (ni, nj) = (p.ni, p.nj);
    let stride = p.stride();
    let np = p.n_panels();
    let nstrip = nj - 1;
    let steps = p.steps;
    let c4 = 1.0 / (4.0 * PI);
    let mut grad = Gradient {
        nodes: vec![0.0; p.nodes.len()],
        vel: vec![0.0; p.vel.len()],
        ..Default::default()
    };
    let mut mubar: Vec<Vec<f64>> = vec![vec![0.0; np]; steps];
    let unsteady = cfg.steady_wake.is_none();
    for n in (0..steps).rev() {
        Tape::start();
        let xs: Vec<Var> = p.nodes[n * stride..(n + 1) * stride]
            .iter()
            .map(|&v| Var::leaf(v))
            .collect();
        let vs: Vec<Var> = p.vel[n * stride..(n + 1) * stride]
            .iter()
            .map(|&v| Var::leaf(v))
            .collect();
        let u = Var::leaf(p.speed);
        let dt = Var::leaf(p.dt);
        let fi = Var::leaf(p.f_inv);
        let ff = Var::leaf(p.f_fric);
        let mus: Vec<Var> = sol.mu[n].iter().map(|&v| Var::leaf(v)).collect();
        let prev: Option<Vec<Var>> =
            (n > 0 && unsteady).then(|| sol.mu[n - 1].iter().map(|&v| Var::leaf(v)).collect());
        let prev2: Option<Vec<Var>> = (n > 1 && unsteady && cfg.dmu_order == 2)
            .then(|| sol.mu[n - 2].iter().map(|&v| Var::leaf(v)).collect());
        let geo = body::<Var>(ni, nj, &xs, &vs, u)?;
        // Wake geometry on the tape, with leaves for the trailing edges of older steps.
        let mut te_leaves: Vec<(usize, Vec<Var>)> = Vec::new();
        let (wgeo, lines_len) = if cfg.lifting {
            let rows = wake_rows(cfg, n);
            let lo = if unsteady { n + 1 - rows } else { n };
            for m in lo..n {
                let xm = &p.nodes[m * stride..(m + 1) * stride];
                let mut leaves = Vec::with_capacity(nj * 6);
                for i in [0, ni] {
                    for j in 0..nj {
                        for d in 0..3 {
                            leaves.push(Var::leaf(xm[(i * nj + j) * 3 + d]));
                        }
                    }
                }
                te_leaves.push((m, leaves));
            }
            let te = |m: usize| -> Vec<V3<Var>> {
                if m == n {
                    te_line(ni, nj, &xs)
                } else {
                    let lv = &te_leaves[m - lo].1;
                    (0..nj)
                        .map(|j| {
                            let a = [lv[j * 3], lv[j * 3 + 1], lv[j * 3 + 2]];
                            let k = (nj + j) * 3;
                            let b = [lv[k], lv[k + 1], lv[k + 2]];
                            scale(add(a, b), Var::cst(0.5))
                        })
                        .collect()
                }
            };
            let lines = wake_lines::<Var>(cfg, n, &te, u, dt);
            (wake_panels(&lines)?, lines.len())
        } else {
            (Vec::new(), 0)
        };
        let out = post::<Var>(
            ni,
            nj,
            cfg,
            &geo,
            &mus,
            prev.as_deref(),
            prev2.as_deref(),
            dt,
            fi,
            ff,
        )?;
        // Sweep 1: the output cotangents of this step.
        let mut seeds = Vec::new();
        for d in 0..3 {
            seeds.push((out.force[d], bars.force.get(n).map_or(0.0, |b| b[d])));
            seeds.push((out.moment[d], bars.moment.get(n).map_or(0.0, |b| b[d])));
            seeds.push((out.pressure[d], bars.pressure.get(n).map_or(0.0, |b| b[d])));
            seeds.push((out.friction[d], bars.friction.get(n).map_or(0.0, |b| b[d])));
        }
        let rec = Tape::take();
        let g1 = rec.gradient(&seeds);
        for (k, m) in mus.iter().enumerate() {
            mubar[n][k] += m.adj(&g1);
        }
        if let Some(pv) = &prev {
            for (k, m) in pv.iter().enumerate() {
                mubar[n - 1][k] += m.adj(&g1);
            }
        }
        if let Some(pv) = &prev2 {
            for (k, m) in pv.iter().enumerate() {
                mubar[n - 2][k] += m.adj(&g1);
            }
        }
        // The linear system of this step, recomputed.
        let kp: Vec<Panel> = geo.iter().map(to_kernel).collect();
        let sigma: Vec<f64> = geo.iter().map(|g| g.sigma.val()).collect();
        let kw: Vec<Panel> = wgeo.iter().map(to_kernel).collect();
        let rows = lines_len.saturating_sub(1);
        let muw_rest = if cfg.lifting {
            wake_strengths(ni, nj, n, rows, &sol.mu)
        } else {
            Vec::new()
        };
        let mut lam = mubar[n].clone();
        if sol.lu.len() == steps {
            lu_solve(&sol.lu[n], &mut lam, true);
        } else {
            let (m, _) = assemble(ni, nj, cfg, &kp, &sigma, &kw, &muw_rest);
            let lu = factor(&m, np).map_err(|e| format!("step {n}: {e}"))?;
            drop(m);
            lu_solve(&lu, &mut lam, true);
        }
        // Strengths of every wake panel (row 0: the current Kutta difference).
        let mu = &sol.mu[n];
        let mut muw = muw_rest;
        for j in 0..nstrip.min(muw.len()) {
            let (first, last) = te_panels(ni, nj, j);
            muw[j] = mu[last] - mu[first];
        }
        // Pair pass, column blocks in parallel.
        let body_blocks: Vec<BlockBars> = (0..np.div_ceil(BLOCK))
            .into_par_iter()
            .map(|b| {
                let cols = b * BLOCK..((b + 1) * BLOCK).min(np);
                let mut pb = vec![PanelBar::default(); cols.len()];
                let mut sb = vec![0.0; cols.len()];
                let mut cb = vec![[0.0; 3]; np];
                for (jj, j) in cols.enumerate() {
                    let pan = &kp[j];
                    for i in 0..np {
                        let pt = kp[i].c;
                        let reg = kernel::regime(pt, pan, cfg.far, i == j);
                        let wo = -lam[i] * mu[j] * c4;
                        let ws = lam[i] * sigma[j] * c4;
                        let (_, src) = kernel::influence_rev(
                            pt,
                            pan,
                            reg,
                            true,
                            wo,
                            ws,
                            &mut cb[i],
                            &mut pb[jj],
                        );
                        sb[jj] += lam[i] * src * c4;
                    }
                }
                (pb, sb, cb)
            })
            .collect();
        let nw = kw.len();
        let wake_blocks: Vec<BlockBars> = (0..nw.div_ceil(BLOCK))
            .into_par_iter()
            .map(|b| {
                let cols = b * BLOCK..((b + 1) * BLOCK).min(nw);
                let mut pb = vec![PanelBar::default(); cols.len()];
                let mut wb = vec![0.0; cols.len()];
                let mut cb = vec![[0.0; 3]; np];
                for (jj, w) in cols.enumerate() {
                    let pan = &kw[w];
                    for i in 0..np {
                        let pt = kp[i].c;
                        let reg = kernel::regime(pt, pan, cfg.far, false);
                        let wo = -lam[i] * muw[w] * c4;
                        let (om, _) = kernel::influence_rev(
                            pt,
                            pan,
                            reg,
                            false,
                            wo,
                            0.0,
                            &mut cb[i],
                            &mut pb[jj],
                        );
                        wb[jj] -= lam[i] * om * c4;
                    }
                }
                (pb, wb, cb)
            })
            .collect();
        // Sweep 2: the geometry cotangents of the linear system.
        let mut cbar = vec![[0.0f64; 3]; np];
        let mut seeds: Vec<(Var, f64)> = Vec::new();
        let push_bar = |g: &Geo<Var>, bar: &PanelBar, seeds: &mut Vec<(Var, f64)>| {
            for k in 0..4 {
                for d in 0..3 {
                    seeds.push((g.r[k][d], bar.r[k][d]));
                }
            }
            for d in 0..3 {
                seeds.push((g.c[d], bar.c[d]));
                seeds.push((g.n[d], bar.n[d]));
            }
            seeds.push((g.area, bar.area));
        };
        let mut j0 = 0;
        for (pb, sb, cb) in &body_blocks {
            for (jj, bar) in pb.iter().enumerate() {
                push_bar(&geo[j0 + jj], bar, &mut seeds);
                seeds.push((geo[j0 + jj].sigma, sb[jj]));
            }
            j0 += pb.len();
            for i in 0..np {
                for d in 0..3 {
                    cbar[i][d] += cb[i][d];
                }
            }
        }
        let mut w0 = 0;
        let mut wbar_mu = vec![0.0; nw];
        for (pb, wb, cb) in &wake_blocks {
            for (jj, bar) in pb.iter().enumerate() {
                push_bar(&wgeo[w0 + jj], bar, &mut seeds);
                wbar_mu[w0 + jj] = wb[jj];
            }
            w0 += pb.len();
            for i in 0..np {
                for d in 0..3 {
                    cbar[i][d] += cb[i][d];
                }
            }
        }
        for i in 0..np {
            for d in 0..3 {
                seeds.push((geo[i].c[d], cbar[i][d]));
            }
        }
        let g2 = rec.gradient(&seeds);
        // Wake strengths of older steps (rows >= 1).
        for k in 1..rows {
            for j in 0..nstrip {
                let (first, last) = te_panels(ni, nj, j);
                let b = wbar_mu[k * nstrip + j];
                mubar[n - k][last] += b;
                mubar[n - k][first] -= b;
            }
        }
        for g in [&g1, &g2] {
            for (k, x) in xs.iter().enumerate() {
                grad.nodes[n * stride + k] += x.adj(g);
            }
            for (k, x) in vs.iter().enumerate() {
                grad.vel[n * stride + k] += x.adj(g);
            }
            for (m, leaves) in &te_leaves {
                for (q, x) in leaves.iter().enumerate() {
                    let (side, rest) = (q / (nj * 3), q % (nj * 3));
                    let i = if side == 0 { 0 } else { ni };
                    grad.nodes[m * stride + i * nj * 3 + rest] += x.adj(g);
                }
            }
            grad.speed += u.adj(g);
            grad.dt += dt.adj(g);
            grad.f_inv += fi.adj(g);
            grad.f_fric += ff.adj(g);
        }
    }
    Tape::start();
    Ok(grad)
}
