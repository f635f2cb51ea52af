//! Post-processing of one step: surface velocities, pressures, friction, forces and moments.

use super::*;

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
) -> PanelResult<Post<T>> {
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
                return Err(PhysicsError::invalid(format!(
                    "panel (i = {i}, j = {j}): the doublet gradient is undetermined (neighbours are collinear)"
                )));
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
