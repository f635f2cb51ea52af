//! The Newton solve with load stepping and step halving, and the free/full DOF maps.

use super::*;

impl Problem {
    /// Solves for the displacements at pressure `p` (and the supports' full values),
    /// starting from `start` (a converged state at pressure `start_p` and load factor
    /// `start_t` of the prescribed values), by adaptive load stepping.
    pub fn solve(
        &self,
        x: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
        start: Option<(&[f64], f64, f64)>,
        stats: &mut Stats,
    ) -> Result<Solution, SolveFailure> {
        let fail = |e: FemError, h: &[HistoryEntry]| SolveFailure {
            error: e,
            history: h.to_vec(),
        };
        let geo = self.geometries(x).map_err(|m| fail(m, &[]))?;
        let (mut u, p0, t0) = match start {
            Some((u, p0, t0)) => (u.to_vec(), p0, t0),
            None => (vec![0.0; 3 * self.n_nodes], 0.0, 0.0),
        };
        let s = &self.settings;
        let started = std::time::Instant::now();
        let mut history = Vec::new();
        let mut done = 0.0f64;
        let mut dt = 1.0 / s.steps.max(1) as f64;
        let mut cuts = 0;
        let mut steps = 0;
        let mut last_ok = u.clone();
        while done < 1.0 {
            let target = (done + dt).min(1.0);
            let pt = p0 + target * (p - p0);
            let tt = t0 + target * (1.0 - t0);
            let mut free = self.gather_free(&u);
            let outcome = self.newton(
                x,
                &geo,
                mu,
                lam,
                pt,
                tt,
                &mut free,
                target,
                &mut history,
                stats,
                started,
            );
            if history.len() > s.max_total {
                return Err(fail(
                    FemError::numerical(format!(
                        "more than {} Newton iterations in total (max_total) at pressure {pt:.6e}, load factor {target:.6}",
                        s.max_total
                    )),
                    &history,
                ));
            }
            if started.elapsed().as_secs_f64() > s.max_seconds {
                return Err(fail(
                    FemError::numerical(format!(
                        "the solve ran past its budget of {} s (max_seconds) after {} Newton iterations, at pressure {pt:.6e}, load factor {target:.6}",
                        s.max_seconds,
                        history.len()
                    )),
                    &history,
                ));
            }
            match outcome {
                Ok(iters) => {
                    u = self.expand(&free, tt);
                    last_ok.clone_from(&u);
                    done = target;
                    steps += 1;
                    cuts = 0;
                    if iters <= 4 {
                        dt *= 2.0;
                    }
                }
                Err(why) => {
                    cuts += 1;
                    if cuts > s.max_cuts {
                        return Err(fail(
                            FemError::numerical(format!(
                                "Newton did not converge at pressure {pt:.6e} (load factor {target:.6}) after {} step cuts: {why}",
                                s.max_cuts
                            )),
                            &history,
                        ));
                    }
                    u.clone_from(&last_ok);
                    dt *= 0.5;
                }
            }
        }
        Ok(Solution { u, history, steps })
    }

    /// Newton iterations at one load; `Ok(iterations)` when converged.
    pub(super) fn newton(
        &self,
        x: &[f64],
        geo: &Geos,
        mu: &[f64],
        lam: &[f64],
        p: f64,
        t: f64,
        free: &mut [f64],
        load: f64,
        history: &mut Vec<HistoryEntry>,
        stats: &mut Stats,
        started: std::time::Instant,
    ) -> FemResult<usize> {
        let eval = |free: &[f64]| -> Option<(Vec<f64>, f64, f64, f64)> {
            let u = self.expand(free, t);
            let (r, fi, fp) = self.residual_at(x, geo, &u, mu, lam, p, t)?;
            let rf = self.gather_free(&r);
            let n = norm(&rf);
            n.is_finite().then_some((rf, n, fi, fp))
        };
        let Some((mut r, mut rn, mut fi, mut fp)) = eval(free) else {
            return Err(FemError::numerical(
                "an element inverts at the start of the step",
            ));
        };
        for it in 0..=self.settings.max_iter {
            let scale = fi.max(fp).max(1e-300);
            if rn <= self.settings.rtol * scale {
                history.push(HistoryEntry {
                    load,
                    iter: it,
                    residual: rn,
                    alpha: 0.0,
                });
                return Ok(it);
            }
            if it == self.settings.max_iter
                || started.elapsed().as_secs_f64() > self.settings.max_seconds
            {
                break;
            }
            let u = self.expand(free, t);
            let t0 = std::time::Instant::now();
            let vals = self
                .tangent(x, geo, &u, mu, lam, p)
                .ok_or_else(|| FemError::numerical("an element is inverted"))?;
            stats.assembly_time += t0.elapsed().as_secs_f64();
            stats.assemblies += 1;
            let t0 = std::time::Instant::now();
            let fac = self.factor(vals, self.symmetric(p))?;
            let mut du: Vec<f64> = r.iter().map(|v| -v).collect();
            fac.solve(&mut du, false);
            stats.factor_time += t0.elapsed().as_secs_f64();
            stats.factorizations += 1;
            if du.iter().any(|v| !v.is_finite()) {
                return Err(FemError::numerical(
                    "the Newton step is not finite (singular tangent)",
                ));
            }
            // A step below round-off of the displacements: converged.
            let du_max = du.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let u_max = free.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if du_max <= 1e-13 * u_max {
                history.push(HistoryEntry {
                    load,
                    iter: it,
                    residual: rn,
                    alpha: 0.0,
                });
                return Ok(it);
            }
            // Backtracking: accept a decrease of |R| or of the residual projected on the
            // step, |du . R(u + alpha du)| <= |du . R(u)| / 2 (Bonet & Wood's criterion,
            // which bending-dominated steps need: their membrane residual grows first).
            let s0 = dotv(&du, &r).abs();
            let mut alpha = 1.0;
            let mut accepted = None;
            for _ in 0..12 {
                let trial: Vec<f64> = free.iter().zip(&du).map(|(a, b)| a + alpha * b).collect();
                if let Some(e) = eval(&trial)
                    && (e.1 <= (1.0 - 1e-4 * alpha) * rn || dotv(&du, &e.0).abs() <= 0.5 * s0)
                {
                    accepted = Some((trial, e));
                    break;
                }
                alpha *= 0.5;
            }
            history.push(HistoryEntry {
                load,
                iter: it,
                residual: rn,
                alpha: if accepted.is_some() { alpha } else { 0.0 },
            });
            match accepted {
                Some((trial, e)) => {
                    free.copy_from_slice(&trial);
                    (r, rn, fi, fp) = e;
                }
                None => {
                    return Err(FemError::numerical(format!(
                        "the line search failed at |R| = {rn:.3e}"
                    )));
                }
            }
        }
        Err(FemError::numerical(format!(
            "no convergence in {} iterations (|R| = {rn:.3e})",
            self.settings.max_iter
        )))
    }

    /// The converged tangent at `u`, factorized (for the adjoint).
    pub fn factor_at(
        &self,
        x: &[f64],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
    ) -> FemResult<Factor> {
        let geo = self.geometries(x)?;
        let vals = self
            .tangent(x, &geo, u, mu, lam, p)
            .ok_or_else(|| FemError::numerical("an element is inverted"))?;
        self.factor(vals, self.symmetric(p))
    }

    /// `K v` for tangent values `vals` (CSC order) and a free vector `v`.
    pub fn matvec(&self, vals: &[f64], v: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.n_free];
        for c in 0..self.n_free {
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                out[self.row_idx[k]] += vals[k] * v[c];
            }
        }
        out
    }

    /// Free part of a full vector.
    pub fn restrict(&self, full: &[f64]) -> Vec<f64> {
        self.gather_free(full)
    }

    /// Full vector (zeros at prescribed dofs) from a free one.
    pub fn prolong(&self, free: &[f64]) -> Vec<f64> {
        let mut u = vec![0.0; 3 * self.n_nodes];
        for (d, &f) in self.free_of.iter().enumerate() {
            if f != usize::MAX {
                u[d] = free[f];
            }
        }
        u
    }
}
