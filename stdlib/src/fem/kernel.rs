//! Element kernels of the compressible Neo-Hookean solid on linear tetrahedra and of the
//! follower pressure on linear triangles, with their hand-derived derivatives.
//!
//! Element (reference coordinates `X_a`, displacements `u_a`, `a = 0..3`):
//!
//! - `D = [X1 - X0, X2 - X0, X3 - X0]`, `V0 = det D / 6`, shape-function gradients
//!   `G_a` = rows of `D^{-1}` for `a = 1..3` and `G_0 = -(G_1 + G_2 + G_3)`;
//! - `F = I + H`, `H = sum_a u_a ⊗ G_a`, `J = det F`;
//! - `psi = mu/2 (tr(F^T F) - 3) - mu ln J + lambda/2 (ln J)^2`,
//!   `P = dpsi/dF = mu (F - F^{-T}) + lambda ln J F^{-T}`;
//! - residual `r_a = V0 P G_a`;
//! - tangent `dP = A : dF = mu dF + (mu - lambda ln J) F^{-T} dF^T F^{-T}
//!   + lambda (F^{-T} : dF) F^{-T}`, so with `g_a = F^{-T} G_a`:
//!   `K_{ai,bk} = V0 [mu δ_ik G_a·G_b + (mu - lambda ln J) g_b,i g_a,k + lambda g_a,i g_b,k]`.
//!
//! Shape derivatives (a perturbation `dX_a` of the nodes, `W = sum_a dX_a ⊗ G_a`): `dV0 =
//! V0 tr W`, `dG_a = -W^T G_a`, `dF = -H W`, hence
//! `dr_a = V0 [tr(W) P - A:(H W) - P W^T] G_a` (forward mode) and, for a multiplier field
//! `λ_a` with `L = sum_a λ_a ⊗ G_a`, `d(λ·r)/dX_a = V0 E G_a` with
//! `E = (P:L) I - H^T (A:L) - L^T P` (reverse mode; `A` has major symmetry).
//! Material derivatives: `dr_a/dmu = V0 (F - F^{-T}) G_a`, `dr_a/dlambda = V0 ln J F^{-T} G_a`.
//!
//! Follower pressure on a triangle `x_0, x_1, x_2` (current positions `x = X + u`, ordered
//! so that the right-hand normal points out of the solid): the area vector
//! `a = (x_1 - x_0) × (x_2 - x_0) / 2 = ∫ J F^{-T} N dA` (Nanson), the nodal load of a
//! chamber pressure `p` is `f_k = -p a / 3`, and `da/dx_j = [w_j]_× / 2` with
//! `w_j = x_{j+2} - x_{j+1}` (indices mod 3): the load stiffness.

use super::mesh::{cross, dot};

/// A 3x3 matrix, row-major.
pub type M3 = [[f64; 3]; 3];

const I3: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

pub(crate) fn det3(m: &M3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

pub(crate) fn inv3(m: &M3, det: f64) -> M3 {
    let d = 1.0 / det;
    [
        [
            (m[1][1] * m[2][2] - m[1][2] * m[2][1]) * d,
            (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * d,
            (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * d,
        ],
        [
            (m[1][2] * m[2][0] - m[1][0] * m[2][2]) * d,
            (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * d,
            (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * d,
        ],
        [
            (m[1][0] * m[2][1] - m[1][1] * m[2][0]) * d,
            (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * d,
            (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * d,
        ],
    ]
}

pub(crate) fn tr(m: &M3) -> M3 {
    let mut t = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            t[i][j] = m[j][i];
        }
    }
    t
}

pub(crate) fn mul(a: &M3, b: &M3) -> M3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    c
}

pub(crate) fn ddot(a: &M3, b: &M3) -> f64 {
    let mut s = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            s += a[i][j] * b[i][j];
        }
    }
    s
}

fn mv(a: &M3, v: &[f64; 3]) -> [f64; 3] {
    [dot(a[0], *v), dot(a[1], *v), dot(a[2], *v)]
}

fn outer_sum<const N: usize>(a: &[[f64; 3]; N], g: &[[f64; 3]; N]) -> M3 {
    let mut m = [[0.0; 3]; 3];
    for n in 0..N {
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] += a[n][i] * g[n][j];
            }
        }
    }
    m
}

/// Reference geometry at an integration point of an element with `N` nodes: the
/// reference gradients `G_a` of the shape functions there and the integration weight
/// `v0` (the volume of a linear tetrahedron, or the quadrature weight times the Jacobian
/// determinant). The kernels below hold for any `N`: with a perturbation `dX_a` of the
/// nodes, `W = sum_a dX_a ⊗ G_a` gives `dv0 = v0 tr W` and `dG_a = -W^T G_a` also for an
/// isoparametric element (`dJ0 = W J0`).
#[derive(Clone, Copy, Debug)]
pub struct GeoN<const N: usize> {
    /// Shape-function gradients `G_a`.
    pub g: [[f64; 3]; N],
    /// Reference volume (integration weight).
    pub v0: f64,
}

/// Reference geometry of a linear tetrahedron.
pub type Geo = GeoN<4>;

/// Reference geometry; `None` for a tetrahedron of non-positive volume.
pub fn geometry(x: &[[f64; 3]; 4]) -> Option<Geo> {
    let mut d = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            d[i][j] = x[j + 1][i] - x[0][i];
        }
    }
    let det = det3(&d);
    if det.is_nan() || det <= 0.0 || !det.is_finite() {
        return None;
    }
    let b = inv3(&d, det);
    let mut g = [[0.0; 3]; 4];
    for a in 1..4 {
        g[a] = b[a - 1];
        for j in 0..3 {
            g[0][j] -= b[a - 1][j];
        }
    }
    Some(Geo { g, v0: det / 6.0 })
}

/// Kinematics and stress of an element.
#[derive(Clone, Copy, Debug)]
pub struct State {
    /// Displacement gradient `H = F - I`.
    pub h: M3,
    /// Deformation gradient.
    pub f: M3,
    /// `F^{-T}`.
    pub fit: M3,
    /// `F - F^{-T}`.
    pub fmf: M3,
    /// `ln J`.
    pub lnj: f64,
    /// `J`.
    pub j: f64,
    /// First Piola-Kirchhoff stress.
    pub p: M3,
    /// Shear modulus.
    pub mu: f64,
    /// Lamé's first parameter.
    pub lam: f64,
}

/// Kinematics at displacements `u`; `None` where `J <= 0` (an inverted element).
pub fn state<const N: usize>(geo: &GeoN<N>, u: &[[f64; 3]; N], mu: f64, lam: f64) -> Option<State> {
    let h = outer_sum(u, &geo.g);
    let mut f = h;
    for i in 0..3 {
        f[i][i] += 1.0;
    }
    // J - 1 = tr H + ((tr H)^2 - tr H^2) / 2 + det H, accurate at small strain.
    let trh = h[0][0] + h[1][1] + h[2][2];
    let trh2 = ddot(&h, &tr(&h));
    let jm1 = trh + 0.5 * (trh * trh - trh2) + det3(&h);
    let j = 1.0 + jm1;
    if jm1.is_nan() || j <= 0.0 || !j.is_finite() {
        return None;
    }
    let fit = tr(&inv3(&f, j));
    let lnj = jm1.ln_1p();
    // F - F^{-T} = H + H^T F^{-T}, without cancellation.
    let htf = mul(&tr(&h), &fit);
    let mut fmf = [[0.0; 3]; 3];
    let mut p = [[0.0; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            fmf[a][b] = h[a][b] + htf[a][b];
            p[a][b] = mu * fmf[a][b] + lam * lnj * fit[a][b];
        }
    }
    Some(State {
        h,
        f,
        fit,
        fmf,
        lnj,
        j,
        p,
        mu,
        lam,
    })
}

impl State {
    /// `A : M`, the linearized stress in direction `M`.
    pub fn a_colon(&self, m: &M3) -> M3 {
        let c = self.mu - self.lam * self.lnj;
        let t = mul(&mul(&self.fit, &tr(m)), &self.fit);
        let tfm = ddot(&self.fit, m);
        let mut out = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                out[i][j] = self.mu * m[i][j] + c * t[i][j] + self.lam * tfm * self.fit[i][j];
            }
        }
        out
    }

    /// Strain energy density.
    pub fn energy(&self) -> f64 {
        let trh = self.h[0][0] + self.h[1][1] + self.h[2][2];
        self.mu * (trh + 0.5 * ddot(&self.h, &self.h)) - self.mu * self.lnj
            + self.lam / 2.0 * self.lnj * self.lnj
    }

    /// Cauchy stress `P F^T / J`.
    pub fn cauchy(&self) -> M3 {
        let mut s = mul(&self.p, &tr(&self.f));
        for r in s.iter_mut() {
            for v in r.iter_mut() {
                *v /= self.j;
            }
        }
        s
    }
}

/// Element residual `r_a = V0 P G_a`.
pub fn residual<const N: usize>(geo: &GeoN<N>, s: &State) -> [[f64; 3]; N] {
    let mut r = [[0.0; 3]; N];
    for a in 0..N {
        r[a] = mv(&s.p, &geo.g[a]).map(|v| v * geo.v0);
    }
    r
}

/// Element tangent `K[3a+i][3b+k]` (row-major 12x12).
pub fn tangent(geo: &Geo, s: &State, k: &mut [f64; 144]) {
    k.fill(0.0);
    tangent_add(geo, s, k);
}

/// Adds an integration point's tangent into `K[3a+i][3b+k]` (row-major `3N x 3N`).
pub fn tangent_add<const N: usize>(geo: &GeoN<N>, s: &State, k: &mut [f64]) {
    let c = s.mu - s.lam * s.lnj;
    let mut sg = [[0.0; 3]; N];
    for a in 0..N {
        // g_a = F^{-T} G_a
        sg[a] = mv(&s.fit, &geo.g[a]);
    }
    let n3 = 3 * N;
    for a in 0..N {
        for b in 0..N {
            let gg = dot(geo.g[a], geo.g[b]) * s.mu;
            for i in 0..3 {
                for kk in 0..3 {
                    let mut v = c * sg[b][i] * sg[a][kk] + s.lam * sg[a][i] * sg[b][kk];
                    if i == kk {
                        v += gg;
                    }
                    k[(3 * a + i) * n3 + 3 * b + kk] += geo.v0 * v;
                }
            }
        }
    }
}

/// Reverse-mode partials of `λ · r` for element multipliers `lm`: with respect to the
/// node coordinates (added into `gx`), and the returned (d/dmu, d/dlambda).
pub fn vjp<const N: usize>(
    geo: &GeoN<N>,
    s: &State,
    lm: &[[f64; 3]; N],
    gx: &mut [[f64; 3]; N],
) -> (f64, f64) {
    let l = outer_sum(lm, &geo.g);
    let pl = ddot(&s.p, &l);
    let al = s.a_colon(&l);
    let hta = mul(&tr(&s.h), &al);
    let ltp = mul(&tr(&l), &s.p);
    let mut e = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            e[i][j] = -hta[i][j] - ltp[i][j];
        }
        e[i][i] += pl;
    }
    for a in 0..N {
        let v = mv(&e, &geo.g[a]);
        for i in 0..3 {
            gx[a][i] += geo.v0 * v[i];
        }
    }
    let mut dmu = 0.0;
    let mut dlam = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            dmu += s.fmf[i][j] * l[i][j];
            dlam += s.lnj * s.fit[i][j] * l[i][j];
        }
    }
    (geo.v0 * dmu, geo.v0 * dlam)
}

/// Forward-mode change of the residual for node perturbations `dx` and material changes
/// `dmu`, `dlam` (added into `dr`).
pub fn jvp<const N: usize>(
    geo: &GeoN<N>,
    s: &State,
    dx: &[[f64; 3]; N],
    dmu: f64,
    dlam: f64,
    dr: &mut [[f64; 3]; N],
) {
    let w = outer_sum(dx, &geo.g);
    let trw = w[0][0] + w[1][1] + w[2][2];
    let ahw = s.a_colon(&mul(&s.h, &w));
    let pwt = mul(&s.p, &tr(&w));
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = trw * s.p[i][j] - ahw[i][j] - pwt[i][j]
                + dmu * s.fmf[i][j]
                + dlam * s.lnj * s.fit[i][j];
        }
    }
    for a in 0..N {
        let v = mv(&m, &geo.g[a]);
        for i in 0..3 {
            dr[a][i] += geo.v0 * v[i];
        }
    }
}

/// `I` (for tests and callers that build homogeneous fields).
pub fn identity() -> M3 {
    I3
}

/// Area vector `a = (x1 - x0) × (x2 - x0) / 2` of a triangle.
pub fn area_vector(x: &[[f64; 3]; 3]) -> [f64; 3] {
    let e1 = [x[1][0] - x[0][0], x[1][1] - x[0][1], x[1][2] - x[0][2]];
    let e2 = [x[2][0] - x[0][0], x[2][1] - x[0][1], x[2][2] - x[0][2]];
    cross(e1, e2).map(|v| 0.5 * v)
}

/// `w_j = x_{j+2} - x_{j+1}`: `da/dx_j · d = w_j × d / 2`.
pub fn edge_w(x: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut w = [[0.0; 3]; 3];
    for j in 0..3 {
        let (a, b) = ((j + 2) % 3, (j + 1) % 3);
        for i in 0..3 {
            w[j][i] = x[a][i] - x[b][i];
        }
    }
    w
}

/// Load stiffness of a pressure face, `dR_k/dx_j = c [w_j]_× / 2` for every `k`, as a
/// row-major 9x9 block (`c` is the signed pressure over 3).
pub fn face_tangent(x: &[[f64; 3]; 3], c: f64, k: &mut [f64; 81]) {
    let w = edge_w(x);
    for kk in 0..3 {
        for j in 0..3 {
            let s = skew(&w[j]);
            for i in 0..3 {
                for m in 0..3 {
                    k[(3 * kk + i) * 9 + 3 * j + m] = 0.5 * c * s[i][m];
                }
            }
        }
    }
}

/// `[w]_×` with `[w]_× d = w × d`.
pub fn skew(w: &[f64; 3]) -> M3 {
    [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]
}
