//! Thwaites friction along the strips from the (blended) stagnation point.

use super::*;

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
pub(super) fn friction_strip<T: Real>(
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
pub(super) fn friction_strip_nose<T: Real>(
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
pub(super) fn friction_marches<T: Real>(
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
