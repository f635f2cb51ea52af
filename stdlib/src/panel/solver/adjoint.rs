//! The exact adjoint of the solve: transposed solves and the blocked contraction of the kernel derivatives.

use super::*;

/// Block of columns handled by one task in the reverse pass (fixed, so the summation
/// order does not depend on the thread count).
pub(super) const BLOCK: usize = 32;

/// The exact adjoint: input cotangents for the per-step output cotangents `bars`, given
/// the forward solution `sol` (only its doublet strengths are read).
pub fn adjoint(
    cfg: &Config,
    p: &Problem<'_>,
    sol: &Solution,
    bars: &OutputBars,
) -> PanelResult<Gradient> {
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
            sol.lu[n].solve_vec(&mut lam, true);
        } else {
            let (m, _) = assemble(ni, nj, cfg, &kp, &sigma, &kw, &muw_rest);
            let lu = factor(&m, np).map_err(|e| e.context(format!("step {n}")))?;
            drop(m);
            lu.solve_vec(&mut lam, true);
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
