//! The linear system: its assembly, the sequential LU (deterministic for any thread count) and the wake strengths.

use super::*;

/// The influence matrix's LU: the toolkit's [`DenseLu`], computed sequentially
/// (`Par::Seq`) so that its rounding, and with it every result, is the same for any
/// thread count. A fixed 2-task split (`Par::rayon(2)`) is deterministic too, but it was
/// slower on the 2-core development machine at every size up to 1260 panels.
pub type Lu = DenseLu<f64>;

/// Factorizes the row-major `n x n` influence matrix `m` (the toolkit's singularity rule).
pub(super) fn factor(m: &[f64], n: usize) -> PanelResult<Lu> {
    DenseLu::factor_row_major(m, n, Par::Seq).map_err(|e| match e {
        FactorError::Singular { ratio, .. } => PhysicsError::numerical(format!(
            "the {n}x{n} influence matrix is singular to working precision (pivot ratio {ratio:.3e}); check the mesh"
        )),
        other => other.into(),
    })
}

/// Index of the first (`i = 0`) and last (`i = ni - 1`) panel of strip `j`.
pub(super) fn te_panels(ni: usize, nj: usize, j: usize) -> (usize, usize) {
    (j, (ni - 1) * (nj - 1) + j)
}

/// Assembles `M` (row-major) and `r` for `M μ = r`:
/// `M_ij = Ω_ij / 4π` plus the Kutta columns of wake row 0,
/// `r_i = Σ_j I_ij σ_j / 4π - Σ_{w, row >= 1} Ω_iw μ_w / 4π`.
pub(super) fn assemble(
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
pub(super) fn wake_strengths(
    ni: usize,
    nj: usize,
    n: usize,
    rows: usize,
    mu: &[Vec<f64>],
) -> Vec<f64> {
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
