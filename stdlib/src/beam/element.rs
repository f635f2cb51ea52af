//! The 3D Euler–Bernoulli frame element (12 DOF: three translations and three rotations
//! per node), its consistent mass, and the assembly of a frame.
//!
//! Local axes of an element from node 1 to node 2: `e1 = (X2 - X1)/L`; `e2` is the
//! reference direction `up` made orthogonal to `e1` (Gram–Schmidt) and normalized;
//! `e3 = e1 × e2`. Section properties per element, in this order:
//! `[EA, EI_y, EI_z, GJ, rho_A, rho_J]` (`EI_y` resists bending about `e2`, i.e. the
//! deflection `w` along `e3` with rotation `θ_y`; `EI_z` the deflection `v` along `e2`;
//! `rho_A` mass per length; `rho_J` rotational inertia per length about the axis).
//!
//! Local stiffness (DOFs `u v w θx θy θz` at node 1, then node 2):
//! axial `EA/L [1 -1; -1 1]`, torsion `GJ/L [1 -1; -1 1]`, bending in the `e1-e2` plane
//! (`v, θz`) `EI_z/L³ [12 6L -12 6L; 6L 4L² -6L 2L²; -12 -6L 12 -6L; 6L 2L² -6L 4L²]`, and in
//! the `e1-e3` plane (`w, θy`) the same with the signs of the `L`-coupling terms flipped
//! (`θy = -dw/dx`). Consistent mass: axial `rho_A L/6 [2 1; 1 2]` (140/420, 70/420),
//! torsion `rho_J L/6 [2 1; 1 2]`, bending `rho_A L/420 [156 22L 54 -13L; 22L 4L² 13L -3L²;
//! 54 13L 156 -22L; -13L -3L² -22L 4L²]` (sign-flipped likewise for `w, θy`). Global
//! matrices are `Tᵀ K T` with `T = diag(Λ, Λ, Λ, Λ)`, `Λ` the rows `e1, e2, e3`.
//!
//! Every formula is generic over [`Real`], so the same code gives exact directional
//! derivatives with respect to node coordinates and section properties ([`Dual`]).
//! [`Frame::contract`] accumulates `Σ_ij G_K[i,j] ∂K_ij/∂θ + G_M[i,j] ∂M_ij/∂θ` for every
//! parameter θ (reverse mode, one dual pass per element parameter) and
//! [`Frame::tangent`] assembles `K̇, Ṁ` along a direction (forward mode, one pass per
//! element). Matrices are dense (`faer::Mat`): the frames of the robot problem have about
//! 84 DOFs, where dense factorizations beat sparse ones.

use super::{BeamError, BeamResult};
use crate::numeric::{Dual, Real};
use faer::Mat;

/// DOFs per node.
pub const NODE_DOF: usize = 6;

/// Section properties per element: `[EA, EI_y, EI_z, GJ, rho_A, rho_J]`.
pub const N_PROPS: usize = 6;

/// A 12×12 element matrix.
pub type ElemMat<T> = [[T; 12]; 12];

fn sub3<T: Real>(a: [T; 3], b: [T; 3]) -> [T; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot3<T: Real>(a: [T; 3], b: [T; 3]) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross3<T: Real>(a: [T; 3], b: [T; 3]) -> [T; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// The element's length and local axes `[e1, e2, e3]` (rows of `Λ`).
pub fn local_axes<T: Real>(x1: [T; 3], x2: [T; 3], up: [f64; 3]) -> (T, [[T; 3]; 3]) {
    let d = sub3(x2, x1);
    let l = dot3(d, d).sqrt();
    let e1 = [d[0] / l, d[1] / l, d[2] / l];
    let u = [T::cst(up[0]), T::cst(up[1]), T::cst(up[2])];
    let p = dot3(u, e1);
    let w = [u[0] - p * e1[0], u[1] - p * e1[1], u[2] - p * e1[2]];
    let n = dot3(w, w).sqrt();
    let e2 = [w[0] / n, w[1] / n, w[2] / n];
    let e3 = cross3(e1, e2);
    (l, [e1, e2, e3])
}

/// Local stiffness and consistent mass of an element of length `l`.
pub fn local_matrices<T: Real>(l: T, p: [T; N_PROPS]) -> (ElemMat<T>, ElemMat<T>) {
    let z = T::cst(0.0);
    let c = |v: f64| T::cst(v);
    let mut k = [[z; 12]; 12];
    let mut m = [[z; 12]; 12];
    let [ea, eiy, eiz, gj, rha, rhj] = p;
    let l2 = l * l;
    let l3 = l2 * l;
    // Two-node rods: axial (0, 6) and torsion (3, 9).
    for (dofs, stiff, mass) in [([0, 6], ea / l, rha * l), ([3, 9], gj / l, rhj * l)] {
        let [a, b] = dofs;
        k[a][a] = stiff;
        k[b][b] = stiff;
        k[a][b] = -stiff;
        k[b][a] = -stiff;
        m[a][a] = mass * c(2.0 / 6.0);
        m[b][b] = mass * c(2.0 / 6.0);
        m[a][b] = mass * c(1.0 / 6.0);
        m[b][a] = mass * c(1.0 / 6.0);
    }
    // Bending: (v, θz) with EI_z, sign +1; (w, θy) with EI_y, sign -1.
    for (dofs, ei, s) in [([1, 5, 7, 11], eiz, 1.0), ([2, 4, 8, 10], eiy, -1.0)] {
        let kb = [
            [c(12.0), c(6.0 * s) * l, c(-12.0), c(6.0 * s) * l],
            [c(6.0 * s) * l, c(4.0) * l2, c(-6.0 * s) * l, c(2.0) * l2],
            [c(-12.0), c(-6.0 * s) * l, c(12.0), c(-6.0 * s) * l],
            [c(6.0 * s) * l, c(2.0) * l2, c(-6.0 * s) * l, c(4.0) * l2],
        ];
        let mb = [
            [c(156.0), c(22.0 * s) * l, c(54.0), c(-13.0 * s) * l],
            [c(22.0 * s) * l, c(4.0) * l2, c(13.0 * s) * l, c(-3.0) * l2],
            [c(54.0), c(13.0 * s) * l, c(156.0), c(-22.0 * s) * l],
            [
                c(-13.0 * s) * l,
                c(-3.0) * l2,
                c(-22.0 * s) * l,
                c(4.0) * l2,
            ],
        ];
        let fk = ei / l3;
        let fm = rha * l / c(420.0);
        for i in 0..4 {
            for j in 0..4 {
                k[dofs[i]][dofs[j]] = fk * kb[i][j];
                m[dofs[i]][dofs[j]] = fm * mb[i][j];
            }
        }
    }
    (k, m)
}

/// `Tᵀ A T` for `T = diag(Λ, Λ, Λ, Λ)`.
fn rotate<T: Real>(a: &ElemMat<T>, lam: &[[T; 3]; 3]) -> ElemMat<T> {
    let z = T::cst(0.0);
    // B = A T, then Tᵀ B.
    let mut b = [[z; 12]; 12];
    for i in 0..12 {
        for bj in 0..4 {
            for j in 0..3 {
                let mut s = z;
                for q in 0..3 {
                    s = s + a[i][3 * bj + q] * lam[q][j];
                }
                b[i][3 * bj + j] = s;
            }
        }
    }
    let mut out = [[z; 12]; 12];
    for bi in 0..4 {
        for i in 0..3 {
            for j in 0..12 {
                let mut s = z;
                for q in 0..3 {
                    s = s + lam[q][i] * b[3 * bi + q][j];
                }
                out[3 * bi + i][j] = s;
            }
        }
    }
    out
}

/// Global stiffness and consistent mass of one element.
pub fn element_matrices<T: Real>(
    x1: [T; 3],
    x2: [T; 3],
    p: [T; N_PROPS],
    up: [f64; 3],
) -> (ElemMat<T>, ElemMat<T>) {
    let (l, lam) = local_axes(x1, x2, up);
    let (k, m) = local_matrices(l, p);
    (rotate(&k, &lam), rotate(&m, &lam))
}

/// A frame: nodes, two-node elements with section properties, and the reference
/// direction of the elements' local `e2` axes.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Node coordinates.
    pub nodes: Vec<[f64; 3]>,
    /// Element connectivity (node indices).
    pub elements: Vec<[usize; 2]>,
    /// Section properties per element.
    pub props: Vec<[f64; N_PROPS]>,
    /// Reference direction for the local `e2` axes.
    pub up: [f64; 3],
}

impl Frame {
    /// Number of DOFs (6 per node).
    pub fn ndof(&self) -> usize {
        NODE_DOF * self.nodes.len()
    }

    /// Checks lengths, orientation and properties; the message says what is wrong.
    pub fn validate(&self) -> BeamResult<()> {
        for (e, &[a, b]) in self.elements.iter().enumerate() {
            if a >= self.nodes.len() || b >= self.nodes.len() || a == b {
                return Err(BeamError::invalid(format!(
                    "element {e} connects nodes {a} and {b}, but there are {} nodes",
                    self.nodes.len()
                )));
            }
            let d = sub3(self.nodes[b], self.nodes[a]);
            let l = dot3(d, d).sqrt();
            if l.is_nan() || l <= 0.0 || !l.is_finite() {
                return Err(BeamError::invalid(format!(
                    "element {e} (nodes {a}-{b}) has length {l}: node coordinates must be distinct and finite"
                )));
            }
            let u = self.up;
            let nu = dot3(u, u).sqrt();
            let c = cross3(d, u);
            let off = dot3(c, c).sqrt();
            if off.is_nan() || off <= 1e-8 * l * nu {
                return Err(BeamError::invalid(format!(
                    "element {e} (nodes {a}-{b}) is parallel to the reference direction up = {u:?}"
                )));
            }
            let p = self.props[e];
            if p[..4].iter().any(|&v| !(v > 0.0 && v.is_finite()))
                || p[4..].iter().any(|&v| !(v >= 0.0 && v.is_finite()))
            {
                return Err(BeamError::invalid(format!(
                    "element {e} has section properties {p:?}: EA, EI_y, EI_z, GJ must be positive and rho_A, rho_J non-negative"
                )));
            }
        }
        Ok(())
    }

    fn dofs(&self, e: usize) -> [usize; 12] {
        let [a, b] = self.elements[e];
        std::array::from_fn(|i| {
            if i < 6 {
                NODE_DOF * a + i
            } else {
                NODE_DOF * b + i - 6
            }
        })
    }

    /// The assembled global stiffness and mass (dense, full size).
    pub fn assemble(&self) -> (Mat<f64>, Mat<f64>) {
        let n = self.ndof();
        let mut k = Mat::zeros(n, n);
        let mut m = Mat::zeros(n, n);
        for e in 0..self.elements.len() {
            let [a, b] = self.elements[e];
            let (ke, me) = element_matrices(self.nodes[a], self.nodes[b], self.props[e], self.up);
            let d = self.dofs(e);
            for i in 0..12 {
                for j in 0..12 {
                    k[(d[i], d[j])] += ke[i][j];
                    m[(d[i], d[j])] += me[i][j];
                }
            }
        }
        (k, m)
    }

    /// Element `e`'s matrices with dual numbers seeded by `seed` (12 entries: node-1
    /// coordinates, node-2 coordinates, six properties).
    fn dual_element(&self, e: usize, seed: &[f64; 12]) -> (ElemMat<Dual>, ElemMat<Dual>) {
        let [a, b] = self.elements[e];
        let x1 = std::array::from_fn(|i| Dual::new(self.nodes[a][i], seed[i]));
        let x2 = std::array::from_fn(|i| Dual::new(self.nodes[b][i], seed[3 + i]));
        let p = std::array::from_fn(|i| Dual::new(self.props[e][i], seed[6 + i]));
        element_matrices(x1, x2, p, self.up)
    }

    /// Reverse mode: for every node coordinate and element property θ, the sum
    /// `Σ_ij gk[i,j] ∂K_ij/∂θ + gm[i,j] ∂M_ij/∂θ` (full-size `gk`, `gm`; either may be
    /// omitted). Returns (per-node `[3]`, per-element `[6]`).
    pub fn contract(
        &self,
        gk: Option<&Mat<f64>>,
        gm: Option<&Mat<f64>>,
    ) -> (Vec<[f64; 3]>, Vec<[f64; N_PROPS]>) {
        let mut gn = vec![[0.0; 3]; self.nodes.len()];
        let mut gp = vec![[0.0; N_PROPS]; self.elements.len()];
        for e in 0..self.elements.len() {
            let d = self.dofs(e);
            let [a, b] = self.elements[e];
            for q in 0..12 {
                let mut seed = [0.0; 12];
                seed[q] = 1.0;
                let (ke, me) = self.dual_element(e, &seed);
                let mut s = 0.0;
                for i in 0..12 {
                    for j in 0..12 {
                        if let Some(g) = gk {
                            s += g[(d[i], d[j])] * ke[i][j].d;
                        }
                        if let Some(g) = gm {
                            s += g[(d[i], d[j])] * me[i][j].d;
                        }
                    }
                }
                match q {
                    0..3 => gn[a][q] += s,
                    3..6 => gn[b][q - 3] += s,
                    _ => gp[e][q - 6] += s,
                }
            }
        }
        (gn, gp)
    }

    /// Forward mode: `K̇` and `Ṁ` along node-coordinate and property tangents.
    pub fn tangent(&self, dn: &[[f64; 3]], dp: &[[f64; N_PROPS]]) -> (Mat<f64>, Mat<f64>) {
        let n = self.ndof();
        let mut k = Mat::zeros(n, n);
        let mut m = Mat::zeros(n, n);
        for e in 0..self.elements.len() {
            let [a, b] = self.elements[e];
            let mut seed = [0.0; 12];
            seed[..3].copy_from_slice(&dn[a]);
            seed[3..6].copy_from_slice(&dn[b]);
            seed[6..].copy_from_slice(&dp[e]);
            let (ke, me) = self.dual_element(e, &seed);
            let d = self.dofs(e);
            for i in 0..12 {
                for j in 0..12 {
                    k[(d[i], d[j])] += ke[i][j].d;
                    m[(d[i], d[j])] += me[i][j].d;
                }
            }
        }
        (k, m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> Frame {
        Frame {
            nodes: vec![[0.0, 0.0, 0.0], [0.7, 0.2, -0.1], [1.1, 0.5, 0.3]],
            elements: vec![[0, 1], [1, 2]],
            props: vec![
                [3.0, 1.5, 0.8, 0.6, 1.2, 0.4],
                [2.0, 0.9, 1.1, 0.5, 0.7, 0.3],
            ],
            up: [0.0, 1.0, 0.0],
        }
    }

    #[test]
    fn element_matrices_are_symmetric_and_rigid_motions_cost_no_energy() {
        let f = frame();
        let (k, m) = f.assemble();
        let n = f.ndof();
        for i in 0..n {
            for j in 0..n {
                assert!((k[(i, j)] - k[(j, i)]).abs() < 1e-12);
                assert!((m[(i, j)] - m[(j, i)]).abs() < 1e-12);
            }
        }
        // A rigid rotation about an arbitrary axis through an arbitrary point: K r = 0.
        let w = [0.3, -0.7, 0.5];
        let c = [0.2, 0.1, -0.4];
        let mut r = vec![0.0; n];
        for (i, x) in f.nodes.iter().enumerate() {
            let u = cross3(w, sub3(*x, c));
            r[6 * i..6 * i + 3].copy_from_slice(&u);
            r[6 * i + 3..6 * i + 6].copy_from_slice(&w);
        }
        for i in 0..n {
            let s: f64 = (0..n).map(|j| k[(i, j)] * r[j]).sum();
            assert!(s.abs() < 1e-12, "row {i}: {s}");
        }
        // The translational mass of a uniform element is rho_A L in every direction.
        let (_, me) = element_matrices([0.0; 3], [2.0, 0.0, 0.0], [1.0; 6], [0.0, 1.0, 0.0]);
        for c in 0..3 {
            let total: f64 = [c, c + 6]
                .iter()
                .flat_map(|&i| [c, c + 6].map(move |j| me[i][j]))
                .sum();
            assert!((total - 2.0).abs() < 1e-14, "direction {c}: {total}");
        }
    }

    #[test]
    fn dual_contraction_matches_finite_differences() {
        let f = frame();
        let n = f.ndof();
        let gk = Mat::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f64 / 11.0 - 0.4);
        let gm = Mat::from_fn(n, n, |i, j| ((i * 5 + j * 2) % 13) as f64 / 13.0 - 0.5);
        let (gn, gp) = f.contract(Some(&gk), Some(&gm));
        let value = |f: &Frame| {
            let (k, m) = f.assemble();
            let mut s = 0.0;
            for i in 0..n {
                for j in 0..n {
                    s += gk[(i, j)] * k[(i, j)] + gm[(i, j)] * m[(i, j)];
                }
            }
            s
        };
        let h = 1e-6;
        for a in 0..3 {
            for c in 0..3 {
                let mut fp = f.clone();
                fp.nodes[a][c] += h;
                let mut fm = f.clone();
                fm.nodes[a][c] -= h;
                let fd = (value(&fp) - value(&fm)) / (2.0 * h);
                assert!(
                    (fd - gn[a][c]).abs() < 1e-7 * fd.abs().max(1.0),
                    "node {a} {c}: {fd} vs {}",
                    gn[a][c]
                );
            }
        }
        for e in 0..2 {
            for c in 0..6 {
                let mut fp = f.clone();
                fp.props[e][c] += h;
                let mut fm = f.clone();
                fm.props[e][c] -= h;
                let fd = (value(&fp) - value(&fm)) / (2.0 * h);
                assert!(
                    (fd - gp[e][c]).abs() < 1e-7 * fd.abs().max(1.0),
                    "prop {e} {c}: {fd} vs {}",
                    gp[e][c]
                );
            }
        }
    }
}
