//! Validation of a problem, the enclosed volume, and the forward solve over all steps.

use super::*;

/// Validates the problem's sizes and values.
pub fn validate(p: &Problem<'_>) -> PanelResult<()> {
    if p.ni < 3 || p.nj < 3 {
        return Err(PhysicsError::invalid(format!(
            "the mesh needs at least 3 panels around and 3 nodes along, got {} and {}",
            p.ni, p.nj
        )));
    }
    if p.steps == 0 {
        return Err(PhysicsError::invalid("no time steps"));
    }
    let n = p.steps * p.stride();
    if p.nodes.len() != n || p.vel.len() != n {
        return Err(PhysicsError::invalid(format!(
            "nodes and velocities must have {n} values, got {} and {}",
            p.nodes.len(),
            p.vel.len()
        )));
    }
    if let Some(k) = p.nodes.iter().chain(p.vel).position(|v| !v.is_finite()) {
        return Err(PhysicsError::invalid(format!(
            "non-finite node coordinate or velocity at flat index {k}"
        )));
    }
    for (name, v) in [
        ("speed", p.speed),
        ("dt", p.dt),
        ("inviscid_scale", p.f_inv),
        ("friction_scale", p.f_fric),
    ] {
        if !v.is_finite() {
            return Err(PhysicsError::invalid(format!(
                "{name} must be finite, got {v}"
            )));
        }
    }
    if p.dt <= 0.0 {
        return Err(PhysicsError::invalid(format!(
            "dt must be positive, got {}",
            p.dt
        )));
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

/// Rejects a node grid whose enclosed volume is not positive: a collapsed (flat) mesh, or
/// one whose normals point inward. The volume is compared with the bounding box's, so the
/// test does not depend on the units.
pub fn check_volume(ni: usize, nj: usize, x: &[f64]) -> PanelResult<()> {
    let vol = volume(ni, nj, x);
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in x.chunks_exact(3) {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    let extent = (0..3)
        .map(|d| (hi[d] - lo[d]).max(0.0))
        .fold(0.0f64, f64::max);
    if vol.is_nan() || vol.abs() <= 1e-12 * extent.powi(3) {
        return Err(PhysicsError::invalid(format!(
            "the mesh encloses no volume ({vol:e}): it is collapsed or flat (a closed body needs a thickness)"
        )));
    }
    if vol < 0.0 {
        return Err(PhysicsError::invalid(
            "the mesh encloses a negative volume: its normals point inward (reverse the around direction)",
        ));
    }
    Ok(())
}

/// Runs the forward solve over all steps. `keep` stores σ, Cp and the wake for export;
/// `keep_lu` keeps the factorizations for the adjoint if they fit in `cfg.lu_budget`.
pub fn solve(cfg: &Config, p: &Problem<'_>, keep: bool, keep_lu: bool) -> PanelResult<Solution> {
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
        if n == 0 {
            check_volume(ni, nj, x)?;
        }
        let geo = body::<f64>(ni, nj, x, v, p.speed).map_err(|e| e.context(format!("step {n}")))?;
        let kp: Vec<Panel> = geo.iter().map(to_kernel).collect();
        let sigma: Vec<f64> = geo.iter().map(|g| g.sigma).collect();
        let (kw, muw, lines) = if cfg.lifting {
            let te = |m: usize| te_line(ni, nj, &p.nodes[m * stride..(m + 1) * stride]);
            let lines = wake_lines::<f64>(cfg, n, &te, p.speed, p.dt);
            let wg = wake_panels(&lines).map_err(|e| e.context(format!("step {n}")))?;
            let rows = lines.len() - 1;
            let muw = wake_strengths(ni, nj, n, rows, &sol.mu);
            (wg.iter().map(to_kernel).collect::<Vec<_>>(), muw, lines)
        } else {
            (Vec::new(), Vec::new(), Vec::new())
        };
        let (m, mut mu) = assemble(ni, nj, cfg, &kp, &sigma, &kw, &muw);
        let lu = factor(&m, kp.len()).map_err(|e| e.context(format!("step {n}")))?;
        lu.solve_vec(&mut mu, false);
        if let Some(k) = mu.iter().position(|v| !v.is_finite()) {
            return Err(PhysicsError::numerical(format!(
                "step {n}: non-finite doublet strength at panel {k}"
            )));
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
            .map_err(|e| e.context(format!("step {n}")))?;
        if out.force.iter().chain(&out.moment).any(|v| !v.is_finite()) {
            return Err(PhysicsError::numerical(format!(
                "step {n}: non-finite force {:?} (a zero edge velocity in the friction model?)",
                out.force
            )));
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
