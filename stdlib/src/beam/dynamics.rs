//! Generalized-alpha dynamics of a linear frame and its periodic steady state.
//!
//! Equations (Chung–Hulbert), spectral radius at infinity `rho_inf ∈ [0, 1]`:
//! `α_m = (2ρ - 1)/(ρ + 1)`, `α_f = ρ/(ρ + 1)`, `γ = 1/2 - α_m + α_f`,
//! `β = (1 - α_m + α_f)²/4`; per step `n → n+1` (`x_{n+1-α} = (1-α) x_{n+1} + α x_n`):
//!
//! ```text
//! M a_{n+1-α_m} + C v_{n+1-α_f} + K d_{n+1-α_f} = F_{n+1-α_f}
//! d_{n+1} = d_n + dt v_n + dt² [(1/2 - β) a_n + β a_{n+1}]
//! v_{n+1} = v_n + dt [(1 - γ) a_n + γ a_{n+1}]
//! ```
//!
//! with Rayleigh damping `C = a_K K + b_M M`. [`Integrator`] steps this recurrence (Rust
//! API; it validates the periodic operator and conserves energy for `rho_inf = 1`).
//!
//! **Periodic steady state** (`beam.periodic`): `N` steps of `dt = 1/(f N)` over one
//! period with `(d, v, a)_N = (d, v, a)_0`. The recurrence has constant coefficients, so
//! the discrete Fourier transform over the period (`x̂_k = Σ_n x_n z_k⁻ⁿ`,
//! `z_k = e^{2πik/N}`) decouples it exactly into one complex linear system per harmonic:
//! with `c_m = (1-α_m) z + α_m`, `c_f = (1-α_f) z + α_f`, `c_γ = (1-γ) + γ z`,
//! `c_β = (1/2-β) + β z`, for `k ≠ 0`
//!
//! ```text
//! ψ_v = dt c_γ/(z-1),  ψ_d = dt² (c_γ + c_β (z-1))/(z-1)²,
//! Z_k = α_k K + μ_k M,  α_k = c_f (ψ_d + a_K ψ_v),  μ_k = c_f b_M ψ_v + c_m,
//! Z_k â_k = c_f F̂_k,  d̂_k = ψ_d â_k,  v̂_k = ψ_v â_k,
//! ```
//!
//! and for the mean (`k = 0`) `v̂_0 = â_0 = 0`, `K d̂_0 = F̂_0`. This is the exact periodic
//! solution of the discrete recurrence (the fixed point the paper iterates to), computed
//! directly; it closes to round-off. Two degenerate cases have a family of periodic
//! solutions, and the operator returns a definite member: a **free-free** frame (no
//! `fixed` nodes) has `K` singular at `k = 0`, so the mean displacement and rotation of the
//! `anchor` node are set to zero (the mean load must be self-equilibrated, which the
//! operator checks); for `rho_inf = 1` with even `N` the Nyquist harmonic of the
//! acceleration is undetermined (`Z = 0`), and it is set to zero.
//!
//! **Derivatives.** The map `F → (d, v, a)` is `W⁻¹ S(θ) W` with `W` the DFT, so the
//! adjoint is the same construction with each harmonic's `S_k` replaced by `S_kᴴ`:
//! `λ_k = Z_k⁻ᴴ (ψ̄_d d̄̂_k + ψ̄_v v̄̂_k + ā̂_k)`, `F̄̂_k = c̄_f λ_k`, then an inverse DFT.
//! For a parameter θ (node coordinates and section properties through `K, M`; `a_K`,
//! `b_M`; `dt` through `f`):
//! `θ̄ = (1/N) Σ_k w_k Re[d̄̂ᴴ â ∂ψ_d + v̄̂ᴴ â ∂ψ_v - λᴴ (∂Z_k) â]` over `k = 0..N/2`
//! (`w_k = 2` except for `k = 0` and the Nyquist term), where
//! `∂Z = ∂α K + α ∂K + ∂μ M + μ ∂M`; the `∂K`, `∂M` terms are gathered into two matrices and contracted with the
//! element derivatives once. Forward mode differentiates the same harmonic solves.
//! The factorizations of every `Z_k` are saved, so a gradient costs one back-substitution
//! per harmonic.

use super::element::{Frame, NODE_DOF};
use super::statics::factor_spd;
use super::{BeamError, BeamResult};
use super::{
    FrameSpec, check_finite, expand, node_tangent, props_cotangent, props_tangent, restrict,
};
use crate::numeric::dense::{DenseLlt, DenseLu, FactorError, Par};
use eel_runtime::operator::{InputCotangents, OutputTangents, expect_arity};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, DerivArgs, OpError, OpInfo, Operator, Registry, Saved, Shape,
    Tensor, Uses,
};
use faer::{Mat, c64};
use std::f64::consts::PI;
use std::sync::Arc;

const NAME: &str = "beam.periodic";

/// Generalized-alpha parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GenAlpha {
    /// α_m.
    pub am: f64,
    /// α_f.
    pub af: f64,
    /// γ.
    pub gamma: f64,
    /// β.
    pub beta: f64,
}

impl GenAlpha {
    /// The Chung–Hulbert parameters for spectral radius `rho_inf ∈ [0, 1]`.
    pub fn new(rho_inf: f64) -> BeamResult<Self> {
        if !(0.0..=1.0).contains(&rho_inf) {
            return Err(BeamError::invalid(format!(
                "rho_inf must be in [0, 1], got {rho_inf}"
            )));
        }
        let am = (2.0 * rho_inf - 1.0) / (rho_inf + 1.0);
        let af = rho_inf / (rho_inf + 1.0);
        let gamma = 0.5 - am + af;
        let beta = (1.0 - am + af).powi(2) / 4.0;
        Ok(GenAlpha {
            am,
            af,
            gamma,
            beta,
        })
    }
}

/// Dense matrix-vector product.
fn matvec(a: &Mat<f64>, x: &[f64]) -> Vec<f64> {
    (0..a.nrows())
        .map(|i| (0..a.ncols()).map(|j| a[(i, j)] * x[j]).sum())
        .collect()
}

/// One state of the recurrence.
#[derive(Clone, Debug, PartialEq)]
pub struct StepState {
    /// Displacements.
    pub d: Vec<f64>,
    /// Velocities.
    pub v: Vec<f64>,
    /// Accelerations.
    pub a: Vec<f64>,
}

/// Generalized-alpha time stepping of `M a + C v + K d = F` (matrices over the free DOFs).
pub struct Integrator {
    k: Mat<f64>,
    c: Mat<f64>,
    m: Mat<f64>,
    dt: f64,
    ga: GenAlpha,
    s: DenseLlt,
}

impl Integrator {
    /// Builds the stepper; `S = (1-α_m) M + (1-α_f) γ dt C + (1-α_f) β dt² K` is factored.
    pub fn new(
        k: &Mat<f64>,
        m: &Mat<f64>,
        a_k: f64,
        b_m: f64,
        dt: f64,
        ga: GenAlpha,
    ) -> BeamResult<Self> {
        let n = k.nrows();
        let c = Mat::from_fn(n, n, |i, j| a_k * k[(i, j)] + b_m * m[(i, j)]);
        let s = Mat::from_fn(n, n, |i, j| {
            (1.0 - ga.am) * m[(i, j)]
                + (1.0 - ga.af) * (ga.gamma * dt * c[(i, j)] + ga.beta * dt * dt * k[(i, j)])
        });
        let s = DenseLlt::factor(s.as_ref(), Par::Seq)
            .map_err(|_| BeamError::numerical("the step matrix is not positive definite"))?;
        Ok(Integrator {
            k: k.clone(),
            c,
            m: m.clone(),
            dt,
            ga,
            s,
        })
    }

    /// The consistent initial acceleration `M a = F - C v - K d`.
    pub fn initial_acceleration(&self, d: &[f64], v: &[f64], f: &[f64]) -> BeamResult<Vec<f64>> {
        let kd = matvec(&self.k, d);
        let cv = matvec(&self.c, v);
        let r: Vec<f64> = (0..f.len()).map(|i| f[i] - kd[i] - cv[i]).collect();
        let llt = DenseLlt::factor(self.m.as_ref(), Par::Seq)
            .map_err(|_| BeamError::numerical("the mass matrix is not positive definite"))?;
        Ok(llt.solve(&r))
    }

    /// One step from `s` (loads `f0` at `t_n`, `f1` at `t_{n+1}`).
    pub fn step(&self, s: &StepState, f0: &[f64], f1: &[f64]) -> StepState {
        let GenAlpha {
            am,
            af,
            gamma,
            beta,
        } = self.ga;
        let dt = self.dt;
        let n = s.d.len();
        let dp: Vec<f64> = (0..n)
            .map(|i| s.d[i] + dt * s.v[i] + dt * dt * (0.5 - beta) * s.a[i])
            .collect();
        let vp: Vec<f64> = (0..n)
            .map(|i| s.v[i] + dt * (1.0 - gamma) * s.a[i])
            .collect();
        let ma = matvec(&self.m, &s.a);
        let cv = matvec(
            &self.c,
            &(0..n)
                .map(|i| (1.0 - af) * vp[i] + af * s.v[i])
                .collect::<Vec<_>>(),
        );
        let kd = matvec(
            &self.k,
            &(0..n)
                .map(|i| (1.0 - af) * dp[i] + af * s.d[i])
                .collect::<Vec<_>>(),
        );
        let rhs: Vec<f64> = (0..n)
            .map(|i| (1.0 - af) * f1[i] + af * f0[i] - am * ma[i] - cv[i] - kd[i])
            .collect();
        let a1 = self.s.solve(&rhs);
        StepState {
            d: (0..n).map(|i| dp[i] + dt * dt * beta * a1[i]).collect(),
            v: (0..n).map(|i| vp[i] + dt * gamma * a1[i]).collect(),
            a: a1,
        }
    }

    /// The energy `½ vᵀ M v + ½ dᵀ K d`.
    pub fn energy(&self, s: &StepState) -> f64 {
        let kd = matvec(&self.k, &s.d);
        let mv = matvec(&self.m, &s.v);
        0.5 * (0..s.d.len())
            .map(|i| s.v[i] * mv[i] + s.d[i] * kd[i])
            .sum::<f64>()
    }
}

/// Scalar coefficients of harmonic `k ≥ 1`.
#[derive(Clone, Copy, Debug)]
struct Coefs {
    cf: c64,
    psi_d: c64,
    psi_v: c64,
    alpha: c64,
    mu: c64,
}

/// The periodic steady-state solver over the free DOFs (a Rust API; `beam.periodic` wraps
/// it).
pub struct PeriodicSolver {
    k: Mat<f64>,
    m: Mat<f64>,
    n_steps: usize,
    dt: f64,
    ga: GenAlpha,
    a_k: f64,
    b_m: f64,
    /// DOFs (free-index) whose mean is pinned at zero (free-free frames).
    anchor: Vec<usize>,
    k0: DenseLlt,
    lus: Vec<Option<(DenseLu<c64>, Vec<f64>)>>,
}

/// A periodic solution: histories `[N][n_free]` and the harmonics needed by derivatives.
pub struct PeriodicSolution {
    /// Displacements at `t_n = n dt`.
    pub d: Vec<Vec<f64>>,
    /// Velocities.
    pub v: Vec<Vec<f64>>,
    /// Accelerations.
    pub a: Vec<Vec<f64>>,
    d0: Vec<f64>,
    ahat: Vec<Vec<c64>>,
}

/// Derivatives of a periodic solution with respect to its parameters.
pub struct PeriodicAdjoint {
    /// Load cotangent `[N][n_free]`.
    pub loads: Vec<Vec<f64>>,
    /// `Σ G_K[i,j] ∂K_ij` gatherer (free × free).
    pub gk: Mat<f64>,
    /// `Σ G_M[i,j] ∂M_ij` gatherer.
    pub gm: Mat<f64>,
    /// Cotangent of `a_K`.
    pub a_k: f64,
    /// Cotangent of `b_M`.
    pub b_m: f64,
    /// Cotangent of `dt`.
    pub dt: f64,
}

fn twiddle(k: usize, n: usize, steps: usize) -> c64 {
    c64::cis(2.0 * PI * ((k * n) % steps) as f64 / steps as f64)
}

impl PeriodicSolver {
    /// Number of harmonics kept (`0..=N/2`).
    fn n_harm(&self) -> usize {
        self.n_steps / 2 + 1
    }

    fn weight(&self, k: usize) -> f64 {
        if k == 0 || 2 * k == self.n_steps {
            1.0
        } else {
            2.0
        }
    }

    /// `x̂_k = Σ_n x_n z_k⁻ⁿ` for `k = 0..=N/2`.
    fn dft(&self, x: &[Vec<f64>]) -> Vec<Vec<c64>> {
        let nf = self.k.nrows();
        (0..self.n_harm())
            .map(|k| {
                let mut out = vec![c64::new(0.0, 0.0); nf];
                for (n, xn) in x.iter().enumerate() {
                    let w = twiddle(k, n, self.n_steps).conj();
                    for (o, &v) in out.iter_mut().zip(xn) {
                        *o += w * v;
                    }
                }
                out
            })
            .collect()
    }

    /// `x_n = (1/N) Σ_k w_k Re(x̂_k z_kⁿ)`.
    fn idft(&self, xh: &[Vec<c64>]) -> Vec<Vec<f64>> {
        let nf = self.k.nrows();
        let inv = 1.0 / self.n_steps as f64;
        (0..self.n_steps)
            .map(|n| {
                let mut out = vec![0.0; nf];
                for (k, xk) in xh.iter().enumerate() {
                    let w = twiddle(k, n, self.n_steps) * (self.weight(k) * inv);
                    for (o, v) in out.iter_mut().zip(xk) {
                        *o += (w * v).re;
                    }
                }
                out
            })
            .collect()
    }

    fn coefs(&self, k: usize) -> Coefs {
        let GenAlpha {
            am,
            af,
            gamma,
            beta,
        } = self.ga;
        let z = twiddle(k, 1, self.n_steps);
        let one = c64::new(1.0, 0.0);
        let cm = z * (1.0 - am) + am;
        let cf = z * (1.0 - af) + af;
        let cg = z * gamma + (1.0 - gamma);
        let cb = z * beta + (0.5 - beta);
        let zm = z - one;
        let dt = self.dt;
        let psi_v = cg * dt / zm;
        let psi_d = (cg + cb * zm) * (dt * dt) / (zm * zm);
        Coefs {
            cf,
            psi_d,
            psi_v,
            alpha: cf * (psi_d + psi_v * self.a_k),
            mu: cf * psi_v * self.b_m + cm,
        }
    }

    /// Whether harmonic `k` is the undetermined Nyquist acceleration of `rho_inf = 1`.
    fn degenerate(&self, k: usize) -> bool {
        2 * k == self.n_steps
            && (self.ga.am - 0.5).abs() < 1e-14
            && (self.ga.af - 0.5).abs() < 1e-14
    }

    /// Factors every harmonic. `k`, `m` are over the free DOFs; `anchor` lists free-index
    /// DOFs whose mean is pinned (empty for a supported frame).
    pub fn new(
        op: &str,
        k: Mat<f64>,
        m: Mat<f64>,
        a_k: f64,
        b_m: f64,
        dt: f64,
        n_steps: usize,
        ga: GenAlpha,
        anchor: Vec<usize>,
    ) -> Result<Self, OpError> {
        let nf = k.nrows();
        let mut kanc = k.clone();
        for &d in &anchor {
            for j in 0..nf {
                kanc[(d, j)] = 0.0;
                kanc[(j, d)] = 0.0;
            }
            kanc[(d, d)] = 1.0;
        }
        let k0 = factor_spd(
            op,
            &kanc,
            "stiffness matrix (mean of the periodic response)",
        )?;
        let mut s = PeriodicSolver {
            k,
            m,
            n_steps,
            dt,
            ga,
            a_k,
            b_m,
            anchor,
            k0,
            lus: vec![],
        };
        let mut lus = vec![None];
        for h in 1..s.n_harm() {
            if s.degenerate(h) {
                lus.push(None);
                continue;
            }
            let c = s.coefs(h);
            // Symmetric diagonal scaling D Z D (D real, so Z's complex symmetry is kept):
            // the frame's DOFs differ by orders of magnitude in stiffness and inertia.
            let dsc: Vec<f64> = (0..nf)
                .map(|i| {
                    1.0 / (c.alpha.norm() * s.k[(i, i)].abs() + c.mu.norm() * s.m[(i, i)].abs())
                        .max(1e-300)
                        .sqrt()
                })
                .collect();
            let z = Mat::from_fn(nf, nf, |i, j| {
                (c.alpha * s.k[(i, j)] + c.mu * s.m[(i, j)]) * (dsc[i] * dsc[j])
            });
            let lu = DenseLu::factor(z.as_ref(), Par::Seq).map_err(|e| match e {
                FactorError::Singular { ratio, .. } => OpError::numerical(
                    op,
                    format!(
                        "the periodic system of harmonic {h} is singular (pivot ratio {ratio:.3e}): is the undamped frame excited at a natural frequency?"
                    ),
                ),
                other => OpError::numerical(op, other.to_string()),
            })?;
            lus.push(Some((lu, dsc)));
        }
        s.lus = lus;
        Ok(s)
    }

    /// `Z⁻¹ b` (or `conj(Z)⁻¹ b`) from the factorization of `D Z D`.
    fn solve_c(f: &(DenseLu<c64>, Vec<f64>), b: &[c64], conj: bool) -> Vec<c64> {
        let (lu, d) = f;
        let mut m = Mat::from_fn(b.len(), 1, |i, _| b[i] * d[i]);
        lu.solve_in_place(m.as_mut(), false, conj);
        (0..b.len()).map(|i| m[(i, 0)] * d[i]).collect()
    }

    fn mat_c(a: &Mat<f64>, x: &[c64]) -> Vec<c64> {
        (0..a.nrows())
            .map(|i| (0..a.ncols()).fold(c64::new(0.0, 0.0), |s, j| s + x[j] * a[(i, j)]))
            .collect()
    }

    /// The mean (k = 0) solve with the anchor rows pinned.
    fn solve_mean(&self, b: &[f64]) -> Vec<f64> {
        let mut b = b.to_vec();
        for &d in &self.anchor {
            b[d] = 0.0;
        }
        self.k0.solve(&b)
    }

    /// The periodic response to loads `[N][n_free]` at `t_n`.
    pub fn solve(&self, op: &str, f: &[Vec<f64>]) -> Result<PeriodicSolution, OpError> {
        let fh = self.dft(f);
        let nf = self.k.nrows();
        let f0: Vec<f64> = fh[0].iter().map(|c| c.re).collect();
        let d0 = self.solve_mean(&f0);
        if !self.anchor.is_empty() {
            let kd = matvec(&self.k, &d0);
            let scale =
                f.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs())) * self.n_steps as f64;
            for &d in &self.anchor {
                if (kd[d] - f0[d]).abs() > 1e-8 * scale + 1e-300 {
                    return Err(OpError::numerical(
                        op,
                        format!(
                            "the mean load over the period is not self-equilibrated (residual {:.3e} at DOF {d}): a free-free frame has no periodic response to it",
                            kd[d] - f0[d]
                        ),
                    ));
                }
            }
        }
        let zero = c64::new(0.0, 0.0);
        let mut ahat = vec![vec![zero; nf]];
        let mut dh = vec![d0.iter().map(|&v| c64::new(v, 0.0)).collect::<Vec<_>>()];
        let mut vh = vec![vec![zero; nf]];
        for h in 1..self.n_harm() {
            let a = match &self.lus[h] {
                Some(lu) => {
                    let c = self.coefs(h);
                    let b: Vec<c64> = fh[h].iter().map(|&x| x * c.cf).collect();
                    let a = Self::solve_c(lu, &b, false);
                    dh.push(a.iter().map(|&x| x * c.psi_d).collect());
                    vh.push(a.iter().map(|&x| x * c.psi_v).collect());
                    a
                }
                None => {
                    dh.push(vec![zero; nf]);
                    vh.push(vec![zero; nf]);
                    vec![zero; nf]
                }
            };
            ahat.push(a);
        }
        Ok(PeriodicSolution {
            d: self.idft(&dh),
            v: self.idft(&vh),
            a: self.idft(&ahat),
            d0,
            ahat,
        })
    }

    /// Reverse mode: cotangents of the histories (`None`: zero) to the parameters.
    pub fn adjoint(
        &self,
        sol: &PeriodicSolution,
        db: Option<&[Vec<f64>]>,
        vb: Option<&[Vec<f64>]>,
        ab: Option<&[Vec<f64>]>,
    ) -> PeriodicAdjoint {
        let nf = self.k.nrows();
        let zero = c64::new(0.0, 0.0);
        let zeros = || vec![vec![zero; nf]; self.n_harm()];
        let dbh = db.map(|x| self.dft(x)).unwrap_or_else(zeros);
        let vbh = vb.map(|x| self.dft(x)).unwrap_or_else(zeros);
        let abh = ab.map(|x| self.dft(x)).unwrap_or_else(zeros);
        let inv = 1.0 / self.n_steps as f64;
        let mut gk = Mat::zeros(nf, nf);
        let mut gm = Mat::zeros(nf, nf);
        let (mut g_ak, mut g_bm, mut g_dt) = (0.0, 0.0, 0.0);
        // Mean: λ0 = K_anc⁻¹ d̄̂_0, F̄̂_0 = P λ0, G_K -= (1/N) (P λ0) d̂_0ᵀ.
        let mut lam0 = self.solve_mean(&dbh[0].iter().map(|c| c.re).collect::<Vec<_>>());
        // solve_mean zeroes the anchor rows of the right-hand side; K_anc maps them to
        // identity, so λ0 vanishes there: λ0 = P λ0.
        for &d in &self.anchor {
            lam0[d] = 0.0;
        }
        for i in 0..nf {
            for j in 0..nf {
                gk[(i, j)] -= inv * lam0[i] * sol.d0[j];
            }
        }
        let mut fbh = vec![lam0.iter().map(|&v| c64::new(v, 0.0)).collect::<Vec<_>>()];
        for h in 1..self.n_harm() {
            let Some(lu) = &self.lus[h] else {
                fbh.push(vec![zero; nf]);
                continue;
            };
            let c = self.coefs(h);
            let w = self.weight(h) * inv;
            let r: Vec<c64> = (0..nf)
                .map(|i| c.psi_d.conj() * dbh[h][i] + c.psi_v.conj() * vbh[h][i] + abh[h][i])
                .collect();
            // Z is complex symmetric: Z⁻ᴴ r = conj-solve of r.
            let lam = Self::solve_c(lu, &r, true);
            fbh.push(lam.iter().map(|&l| l * c.cf.conj()).collect());
            let a = &sol.ahat[h];
            let ka = Self::mat_c(&self.k, a);
            let ma = Self::mat_c(&self.m, a);
            let lka: c64 = (0..nf).map(|i| lam[i].conj() * ka[i]).sum();
            let lma: c64 = (0..nf).map(|i| lam[i].conj() * ma[i]).sum();
            let dba: c64 = (0..nf).map(|i| dbh[h][i].conj() * a[i]).sum();
            let vba: c64 = (0..nf).map(|i| vbh[h][i].conj() * a[i]).sum();
            for i in 0..nf {
                let li = lam[i].conj();
                for j in 0..nf {
                    let p = li * a[j];
                    gk[(i, j)] -= w * (c.alpha * p).re;
                    gm[(i, j)] -= w * (c.mu * p).re;
                }
            }
            g_ak -= w * (c.cf * c.psi_v * lka).re;
            g_bm -= w * (c.cf * c.psi_v * lma).re;
            let dt = self.dt;
            let dalpha = c.cf * (c.psi_d * 2.0 + c.psi_v * self.a_k) / dt;
            let dmu = c.cf * c.psi_v * self.b_m / dt;
            g_dt +=
                w * (dba * c.psi_d * 2.0 / dt + vba * c.psi_v / dt - dalpha * lka - dmu * lma).re;
        }
        PeriodicAdjoint {
            loads: self.idft(&fbh),
            gk,
            gm,
            a_k: g_ak,
            b_m: g_bm,
            dt: g_dt,
        }
    }

    /// Forward mode: tangents of loads `[N][n_free]`, `K̇`, `Ṁ` (free × free), `ȧ_K`,
    /// `ḃ_M`, `ḋt` to tangents of the histories `(ḋ, v̇, ȧ)`.
    pub fn tangent(
        &self,
        sol: &PeriodicSolution,
        fd: Option<&[Vec<f64>]>,
        kd: &Mat<f64>,
        md: &Mat<f64>,
        akd: f64,
        bmd: f64,
        dtd: f64,
    ) -> [Vec<Vec<f64>>; 3] {
        let nf = self.k.nrows();
        let zero = c64::new(0.0, 0.0);
        let fdh = fd
            .map(|x| self.dft(x))
            .unwrap_or_else(|| vec![vec![zero; nf]; self.n_harm()]);
        let kd0 = matvec(kd, &sol.d0);
        let r0: Vec<f64> = (0..nf).map(|i| fdh[0][i].re - kd0[i]).collect();
        let d0 = self.solve_mean(&r0);
        let mut dh = vec![d0.iter().map(|&v| c64::new(v, 0.0)).collect::<Vec<_>>()];
        let mut vh = vec![vec![zero; nf]];
        let mut ah = vec![vec![zero; nf]];
        for h in 1..self.n_harm() {
            let Some(lu) = &self.lus[h] else {
                dh.push(vec![zero; nf]);
                vh.push(vec![zero; nf]);
                ah.push(vec![zero; nf]);
                continue;
            };
            let c = self.coefs(h);
            let dt = self.dt;
            let a = &sol.ahat[h];
            let alpha_d =
                c.cf * (c.psi_v * akd + (c.psi_d * 2.0 + c.psi_v * self.a_k) * (dtd / dt));
            let mu_d = c.cf * c.psi_v * (bmd + self.b_m * dtd / dt);
            let ka = Self::mat_c(&self.k, a);
            let ma = Self::mat_c(&self.m, a);
            let kda = Self::mat_c(kd, a);
            let mda = Self::mat_c(md, a);
            let r: Vec<c64> = (0..nf)
                .map(|i| {
                    c.cf * fdh[h][i]
                        - alpha_d * ka[i]
                        - c.alpha * kda[i]
                        - mu_d * ma[i]
                        - c.mu * mda[i]
                })
                .collect();
            let ad = Self::solve_c(lu, &r, false);
            dh.push(
                (0..nf)
                    .map(|i| c.psi_d * ad[i] + c.psi_d * (2.0 * dtd / dt) * a[i])
                    .collect(),
            );
            vh.push(
                (0..nf)
                    .map(|i| c.psi_v * ad[i] + c.psi_v * (dtd / dt) * a[i])
                    .collect(),
            );
            ah.push(ad);
        }
        [self.idft(&dh), self.idft(&vh), self.idft(&ah)]
    }
}

/// The `beam.periodic` operator.
#[derive(Clone, Debug, PartialEq)]
pub struct BeamPeriodic {
    /// Frame attributes.
    pub spec: FrameSpec,
    /// Spectral radius at infinity.
    pub rho_inf: f64,
    /// The node whose mean motion is pinned for a free-free frame.
    pub anchor: usize,
}

struct State {
    frame: Frame,
    free: Vec<usize>,
    solver: PeriodicSolver,
    sol: PeriodicSolution,
    freq: f64,
}

impl BeamPeriodic {
    fn run(&self, inputs: &[&Tensor]) -> Result<State, OpError> {
        let frame = self.spec.frame(NAME, inputs[0], inputs[1])?;
        check_finite(NAME, "loads", inputs[2])?;
        let freq = inputs[3].data()[0];
        if !(freq > 0.0 && freq.is_finite()) {
            return Err(OpError::invalid(
                NAME,
                format!("the frequency must be positive and finite, got {freq}"),
            ));
        }
        let dmp = inputs[4].data();
        if !(dmp.iter().all(|v| *v >= 0.0 && v.is_finite())) {
            return Err(OpError::invalid(
                NAME,
                format!("damping [a_K, b_M] must be non-negative and finite, got {dmp:?}"),
            ));
        }
        let n = frame.nodes.len();
        let free = self.spec.free_dofs(NAME, n)?;
        let n_steps = inputs[2].dims()[0];
        let ga = GenAlpha::new(self.rho_inf).map_err(|e| e.at(NAME))?;
        let anchor = if self.spec.fixed.is_empty() {
            (0..NODE_DOF).map(|c| NODE_DOF * self.anchor + c).collect()
        } else {
            vec![]
        };
        let (k, m) = frame.assemble();
        let dt = 1.0 / (freq * n_steps as f64);
        let solver = PeriodicSolver::new(
            NAME,
            restrict(&k, &free),
            restrict(&m, &free),
            dmp[0],
            dmp[1],
            dt,
            n_steps,
            ga,
            anchor,
        )?;
        let loads = gather_history(inputs[2].data(), &free, n_steps, n);
        let sol = solver.solve(NAME, &loads)?;
        Ok(State {
            frame,
            free,
            solver,
            sol,
            freq,
        })
    }
}

/// `[N, n, 6]` data to `[N][n_free]`.
fn gather_history(data: &[f64], free: &[usize], n_steps: usize, n: usize) -> Vec<Vec<f64>> {
    let nd = n * NODE_DOF;
    (0..n_steps)
        .map(|s| free.iter().map(|&d| data[s * nd + d]).collect())
        .collect()
}

/// `[N][n_free]` to `[N, n, 6]` data (zeros at clamped DOFs).
fn scatter_history(h: &[Vec<f64>], free: &[usize], n: usize, out: &mut [f64]) {
    let nd = n * NODE_DOF;
    out.fill(0.0);
    for (s, row) in h.iter().enumerate() {
        for (i, &d) in free.iter().enumerate() {
            out[s * nd + d] = row[i];
        }
    }
}

impl Operator for BeamPeriodic {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(NAME, inputs, 5)?;
        let (n, _) = self.spec.check_shapes(NAME, inputs, inputs[0], inputs[1])?;
        let steps = match inputs[2].dims() {
            [s, nn, 6] if *nn == n && *s >= 2 => *s,
            _ => {
                return Err(OpError::shape(
                    NAME,
                    inputs,
                    format!("loads must have shape [steps, {n}, 6] with steps >= 2"),
                ));
            }
        };
        if inputs[3].numel() != 1 || inputs[3].rank() > 1 {
            return Err(OpError::shape(NAME, inputs, "freq must be a scalar"));
        }
        if inputs[4].dims() != [2] {
            return Err(OpError::shape(
                NAME,
                inputs,
                "damping must have shape [2] ([a_K, b_M] of C = a_K K + b_M M)",
            ));
        }
        if self.spec.fixed.is_empty() && self.anchor >= n {
            return Err(OpError::invalid(
                NAME,
                format!("anchor node {} is not one of 0..{n}", self.anchor),
            ));
        }
        let s = Shape::new(&[steps, n, 6]);
        Ok(vec![s.clone(), s.clone(), s])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let st = self.run(inputs)?;
        let n = st.frame.nodes.len();
        scatter_history(&st.sol.d, &st.free, n, outputs[0].data_mut());
        scatter_history(&st.sol.v, &st.free, n, outputs[1].data_mut());
        scatter_history(&st.sol.a, &st.free, n, outputs[2].data_mut());
        Ok(save.then(|| Box::new(st) as Box<dyn std::any::Any + Send + Sync>))
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let st = args.saved::<State>()?;
        let n = st.frame.nodes.len();
        let steps = st.solver.n_steps;
        let hist = |t: &Tensor| {
            if t.data().iter().all(|&v| v == 0.0) {
                None
            } else {
                Some(gather_history(t.data(), &st.free, steps, n))
            }
        };
        let (db, vb, ab) = (hist(&cot[0]), hist(&cot[1]), hist(&cot[2]));
        let adj = st
            .solver
            .adjoint(&st.sol, db.as_deref(), vb.as_deref(), ab.as_deref());
        let mut out: InputCotangents = vec![None, None, None, None, None].into();
        if wanted[0] || wanted[1] {
            let nd = st.frame.ndof();
            let (gn, gp) = st.frame.contract(
                Some(&expand(&adj.gk, &st.free, nd)),
                Some(&expand(&adj.gm, &st.free, nd)),
            );
            if wanted[0] {
                out[0] = Some(Tensor::new(
                    args.input_shape(0).clone(),
                    gn.into_iter().flatten().collect(),
                )?);
            }
            if wanted[1] {
                out[1] = Some(props_cotangent(&gp, args.input_shape(1))?);
            }
        }
        if wanted[2] {
            let mut t = args.uninit(args.input_shape(2));
            scatter_history(&adj.loads, &st.free, n, t.data_mut());
            out[2] = Some(t);
        }
        if wanted[3] {
            // dt = 1/(f N): ∂dt/∂f = -dt/f.
            let dt = st.solver.dt;
            out[3] = Some(Tensor::new(
                args.input_shape(3).clone(),
                vec![-adj.dt * dt / st.freq],
            )?);
        }
        if wanted[4] {
            out[4] = Some(Tensor::new([2], vec![adj.a_k, adj.b_m])?);
        }
        Ok(out)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let st = args.saved::<State>()?;
        let n = st.frame.nodes.len();
        let nf = st.free.len();
        let steps = st.solver.n_steps;
        let (kd, md) = if tan[0].is_some() || tan[1].is_some() {
            let dn = node_tangent(tan[0], n);
            let dp = props_tangent(tan[1], st.frame.elements.len());
            let (kd, md) = st.frame.tangent(&dn, &dp);
            (restrict(&kd, &st.free), restrict(&md, &st.free))
        } else {
            (Mat::zeros(nf, nf), Mat::zeros(nf, nf))
        };
        let fd = tan[2].map(|t| gather_history(t.data(), &st.free, steps, n));
        let dtd = tan[3].map_or(0.0, |t| -t.data()[0] * st.solver.dt / st.freq);
        let (akd, bmd) = tan[4].map_or((0.0, 0.0), |t| (t.data()[0], t.data()[1]));
        let hs = st
            .solver
            .tangent(&st.sol, fd.as_deref(), &kd, &md, akd, bmd, dtd);
        let mut out = OutputTangents::new();
        for h in &hs {
            let mut t = args.uninit(args.output_shape(0));
            scatter_history(h, &st.free, n, t.data_mut());
            out.push(t);
        }
        Ok(out)
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

pub(crate) fn register(r: &mut Registry) -> Result<(), OpError> {
    let mut attrs = vec![
        AttrSpec::optional("rho_inf", AttrKind::Float, Attr::Float(0.9)),
        AttrSpec::optional("anchor", AttrKind::Int, Attr::Int(0)),
    ];
    attrs.extend(FrameSpec::attr_specs());
    r.register(
        OpInfo::new(
            NAME,
            "periodic steady state of a 3D frame under periodic nodal loads (generalized-alpha, Rayleigh damping)",
            Arity::Fixed(vec!["nodes", "props", "loads", "freq", "damping"]),
            attrs,
            |a| {
                let spec = FrameSpec::from_attrs(NAME, a)?;
                let rho_inf = a.float(NAME, "rho_inf")?;
                GenAlpha::new(rho_inf).map_err(|e| e.at(NAME))?;
                let anchor = a.int(NAME, "anchor")?;
                if anchor < 0 {
                    return Err(OpError::invalid(NAME, format!("anchor must be a node index, got {anchor}")));
                }
                Ok(Arc::new(BeamPeriodic { spec, rho_inf, anchor: anchor as usize }) as Arc<dyn Operator>)
            },
        )
        .with_outputs(&["displacement", "velocity", "acceleration"]),
    )
}
