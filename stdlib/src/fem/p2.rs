//! The quadratic (P2) discretization: 10-node tetrahedra and 6-node triangles built from a
//! linear tetrahedral mesh, their shape functions and quadrature rules, and the kernels
//! of the follower pressure on quadratic triangles with their hand-derived derivatives.
//! The solid's integration-point kernels (stress, tangent, shape and material
//! derivatives) are those of [`super::kernel`], which hold for any number of nodes.
//!
//! Topology: one mid-edge node per unique edge of the linear mesh, numbered after the
//! `N` corner nodes in order of first appearance. Its reference coordinates are the mean
//! of the edge's end nodes (so the elements are straight-sided and a shape derivative
//! with respect to a mid node is split equally onto the two corners, [`Topology::lift`]
//! and [`Topology::reduce`]).
//!
//! Tetrahedron (barycentric `L_0 = 1 - ξ_1 - ξ_2 - ξ_3`, `L_i = ξ_i`): corner functions
//! `N_i = L_i (2 L_i - 1)`, edge functions `N_ij = 4 L_i L_j` on the edges
//! [`TET_EDGES`]; at an integration point `J0 = sum_a X_a ⊗ dN_a/dξ`, `G_a = J0^{-T}
//! dN_a/dξ`, weight `w_q det J0`. Quadrature: the 4-point rule of degree 2 (barycentric
//! `(a, b, b, b)` and permutations, `a = (5 + 3 √5)/20`, `b = (5 - √5)/20`, weights 1/4 of
//! the volume), exact for the linear-elastic stiffness and residual of a straight-sided
//! P2 tetrahedron (strains linear, integrand of degree 2), hence a full-rank tangent.
//!
//! Triangle (`L_0 = 1 - ξ - η`, `L_1 = ξ`, `L_2 = η`; mid nodes 3, 4, 5 on the edges
//! 0-1, 1-2, 2-0): `x(ξ, η) = sum_a x_a N_a`, `n = x_ξ × x_η` (`∫ n dξ dη = ∫ J F^{-T} N
//! dA`, Nanson). The load on node `a` of a face with chamber pressure `s p` is
//! `f_a = -s p ∫ N_a n dξ dη`; the residual carries `+s p ∫ N_a n`. Its load stiffness:
//! `dn/dx_b = [v_b]_×` with `v_b = N_b,η x_ξ - N_b,ξ x_η`. The integrands (`N_a n`,
//! `u · n`, `N_a [v_b]_×`) are polynomials of degree 4, integrated exactly by the 6-point
//! degree-4 rule (Dunavant) used here.

use super::kernel::{self, GeoN};
use super::mesh::cross;
use std::collections::HashMap;

/// Local corner pairs of the six edge nodes 4..9 of a 10-node tetrahedron.
pub const TET_EDGES: [[usize; 2]; 6] = [[0, 1], [1, 2], [0, 2], [0, 3], [1, 3], [2, 3]];

/// Integration points of a quadratic tetrahedron.
pub const NQ: usize = 4;

/// Integration points of a quadratic triangle.
pub const NQF: usize = 6;

/// Geometry of a quadratic tetrahedron: one [`GeoN`] per integration point.
pub type Geo10 = [GeoN<10>; NQ];

/// Shape functions and their reference derivatives at a tetrahedron's integration point.
#[derive(Clone, Copy, Debug)]
pub struct TetPoint {
    /// `N_a`.
    pub n: [f64; 10],
    /// `dN_a/dξ_k`.
    pub dn: [[f64; 3]; 10],
    /// Quadrature weight (reference volume 1/6).
    pub w: f64,
}

/// Shape functions of the 10-node tetrahedron at `ξ`.
pub fn tet_shape(xi: [f64; 3], w: f64) -> TetPoint {
    let l = [1.0 - xi[0] - xi[1] - xi[2], xi[0], xi[1], xi[2]];
    let dl = [
        [-1.0, -1.0, -1.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ];
    let mut n = [0.0; 10];
    let mut dn = [[0.0; 3]; 10];
    for i in 0..4 {
        n[i] = l[i] * (2.0 * l[i] - 1.0);
        for k in 0..3 {
            dn[i][k] = (4.0 * l[i] - 1.0) * dl[i][k];
        }
    }
    for (e, &[i, j]) in TET_EDGES.iter().enumerate() {
        n[4 + e] = 4.0 * l[i] * l[j];
        for k in 0..3 {
            dn[4 + e][k] = 4.0 * (l[i] * dl[j][k] + l[j] * dl[i][k]);
        }
    }
    TetPoint { n, dn, w }
}

/// The 4-point degree-2 tetrahedron rule.
pub fn tet_rule() -> [TetPoint; NQ] {
    let s5 = 5.0f64.sqrt();
    let a = (5.0 + 3.0 * s5) / 20.0;
    let b = (5.0 - s5) / 20.0;
    let w = 1.0 / 24.0;
    [
        tet_shape([b, b, b], w),
        tet_shape([a, b, b], w),
        tet_shape([b, a, b], w),
        tet_shape([b, b, a], w),
    ]
}

/// Integration-point geometries of a 10-node tetrahedron; `None` if the Jacobian
/// determinant is not positive at a point.
pub fn geometry(x: &[[f64; 3]; 10], rule: &[TetPoint; NQ]) -> Option<Geo10> {
    let mut out = [GeoN {
        g: [[0.0; 3]; 10],
        v0: 0.0,
    }; NQ];
    for (q, pt) in rule.iter().enumerate() {
        let mut j0 = [[0.0; 3]; 3];
        for a in 0..10 {
            for i in 0..3 {
                for k in 0..3 {
                    j0[i][k] += x[a][i] * pt.dn[a][k];
                }
            }
        }
        let det = kernel::det3(&j0);
        if det.is_nan() || det <= 0.0 || !det.is_finite() {
            return None;
        }
        let ji = kernel::inv3(&j0, det);
        for a in 0..10 {
            for i in 0..3 {
                out[q].g[a][i] = (0..3).map(|k| pt.dn[a][k] * ji[k][i]).sum();
            }
        }
        out[q].v0 = pt.w * det;
    }
    Some(out)
}

/// Shape functions and derivatives at a triangle's integration point.
#[derive(Clone, Copy, Debug)]
pub struct TriPoint {
    /// `N_a`.
    pub n: [f64; 6],
    /// `dN_a/dξ`.
    pub dxi: [f64; 6],
    /// `dN_a/dη`.
    pub deta: [f64; 6],
    /// Quadrature weight (reference area 1/2).
    pub w: f64,
}

fn tri_shape(xi: f64, eta: f64, w: f64) -> TriPoint {
    let l = [1.0 - xi - eta, xi, eta];
    let dl = [[-1.0, -1.0], [1.0, 0.0], [0.0, 1.0]];
    let mut p = TriPoint {
        n: [0.0; 6],
        dxi: [0.0; 6],
        deta: [0.0; 6],
        w,
    };
    for i in 0..3 {
        p.n[i] = l[i] * (2.0 * l[i] - 1.0);
        p.dxi[i] = (4.0 * l[i] - 1.0) * dl[i][0];
        p.deta[i] = (4.0 * l[i] - 1.0) * dl[i][1];
    }
    for (e, (i, j)) in [(0usize, 1usize), (1, 2), (2, 0)].into_iter().enumerate() {
        p.n[3 + e] = 4.0 * l[i] * l[j];
        p.dxi[3 + e] = 4.0 * (l[i] * dl[j][0] + l[j] * dl[i][0]);
        p.deta[3 + e] = 4.0 * (l[i] * dl[j][1] + l[j] * dl[i][1]);
    }
    p
}

/// The 6-point degree-4 triangle rule (Dunavant).
pub fn tri_rule() -> [TriPoint; NQF] {
    let (a1, w1) = (0.445_948_490_915_964_9, 0.223_381_589_678_011_5 / 2.0);
    let (a2, w2) = (0.091_576_213_509_770_74, 0.109_951_743_655_321_87 / 2.0);
    let (b1, b2) = (1.0 - 2.0 * a1, 1.0 - 2.0 * a2);
    [
        tri_shape(a1, a1, w1),
        tri_shape(b1, a1, w1),
        tri_shape(a1, b1, w1),
        tri_shape(a2, a2, w2),
        tri_shape(b2, a2, w2),
        tri_shape(a2, b2, w2),
    ]
}

/// Tangents `x_ξ`, `x_η` and the vectors `v_b = N_b,η x_ξ - N_b,ξ x_η` (`dn/dx_b =
/// [v_b]_×`) at a triangle point.
fn tri_frame(x: &[[f64; 3]; 6], q: &TriPoint) -> ([f64; 3], [f64; 3], [[f64; 3]; 6]) {
    let mut xs = [0.0; 3];
    let mut xe = [0.0; 3];
    for a in 0..6 {
        for i in 0..3 {
            xs[i] += x[a][i] * q.dxi[a];
            xe[i] += x[a][i] * q.deta[a];
        }
    }
    let mut v = [[0.0; 3]; 6];
    for b in 0..6 {
        for i in 0..3 {
            v[b][i] = q.deta[b] * xs[i] - q.dxi[b] * xe[i];
        }
    }
    (xs, xe, v)
}

/// `∫ N_a n dξ dη` for the six nodes of a quadratic triangle at positions `x`.
pub fn face_load(x: &[[f64; 3]; 6], rule: &[TriPoint; NQF]) -> [[f64; 3]; 6] {
    let mut f = [[0.0; 3]; 6];
    for q in rule {
        let (xs, xe, _) = tri_frame(x, q);
        let n = cross(xs, xe);
        for a in 0..6 {
            for i in 0..3 {
                f[a][i] += q.w * q.n[a] * n[i];
            }
        }
    }
    f
}

/// Load stiffness `c d(∫ N_a n)/dx_b = c ∫ N_a [v_b]_×` as a row-major 18x18 block.
pub fn face_tangent(x: &[[f64; 3]; 6], c: f64, rule: &[TriPoint; NQF], k: &mut [f64]) {
    k.fill(0.0);
    for q in rule {
        let (_, _, v) = tri_frame(x, q);
        for b in 0..6 {
            let s = kernel::skew(&v[b]);
            for a in 0..6 {
                let wa = c * q.w * q.n[a];
                for i in 0..3 {
                    for m in 0..3 {
                        k[(3 * a + i) * 18 + 3 * b + m] += wa * s[i][m];
                    }
                }
            }
        }
    }
}

/// For nodal multipliers `lm`: `sum_a lm_a · ∫ N_a n` (returned) and its gradient with
/// respect to the node positions, `g_b = ∫ Λ × v_b` with `Λ = sum_a N_a lm_a`.
pub fn face_vjp(
    x: &[[f64; 3]; 6],
    lm: &[[f64; 3]; 6],
    rule: &[TriPoint; NQF],
) -> (f64, [[f64; 3]; 6]) {
    let mut val = 0.0;
    let mut g = [[0.0; 3]; 6];
    for q in rule {
        let (xs, xe, v) = tri_frame(x, q);
        let n = cross(xs, xe);
        let mut big = [0.0; 3];
        for a in 0..6 {
            for i in 0..3 {
                big[i] += q.n[a] * lm[a][i];
            }
        }
        val += q.w * super::mesh::dot(big, n);
        for b in 0..6 {
            let c = cross(big, v[b]);
            for i in 0..3 {
                g[b][i] += q.w * c[i];
            }
        }
    }
    (val, g)
}

/// Change of `∫ N_a n` for node perturbations `dx`: `∫ N_a sum_b v_b × dx_b`.
pub fn face_jvp(x: &[[f64; 3]; 6], dx: &[[f64; 3]; 6], rule: &[TriPoint; NQF]) -> [[f64; 3]; 6] {
    let mut out = [[0.0; 3]; 6];
    for q in rule {
        let (_, _, v) = tri_frame(x, q);
        let mut dn = [0.0; 3];
        for b in 0..6 {
            let c = cross(v[b], dx[b]);
            for i in 0..3 {
                dn[i] += c[i];
            }
        }
        for a in 0..6 {
            for i in 0..3 {
                out[a][i] += q.w * q.n[a] * dn[i];
            }
        }
    }
    out
}

/// The quadratic topology of a linear tetrahedral mesh.
#[derive(Clone, Debug)]
pub struct Topology {
    /// Number of corner (linear-mesh) nodes.
    pub n_corner: usize,
    /// Corner nodes of each edge; edge `i` has the mid node `n_corner + i`.
    pub edges: Vec<[usize; 2]>,
    /// 10-node tetrahedra: the four corners, then the mid nodes of [`TET_EDGES`].
    pub tets: Vec<[usize; 10]>,
    /// Offset of each mid node from its edge's midpoint (zero: straight edges; set by
    /// [`Topology::curve`] from a second-order mesh's edge nodes).
    pub offsets: Vec<[f64; 3]>,
    edge_of: HashMap<[usize; 2], usize>,
}

impl Topology {
    /// The edges and 10-node tetrahedra of a linear mesh with `n_corner` nodes.
    pub fn new(n_corner: usize, tets: &[[usize; 4]]) -> Topology {
        let mut edge_of: HashMap<[usize; 2], usize> = HashMap::new();
        let mut edges = Vec::new();
        let mut out = Vec::with_capacity(tets.len());
        for t in tets {
            let mut t10 = [0usize; 10];
            t10[..4].copy_from_slice(t);
            for (e, &[i, j]) in TET_EDGES.iter().enumerate() {
                let key = [t[i].min(t[j]), t[i].max(t[j])];
                let id = *edge_of.entry(key).or_insert_with(|| {
                    edges.push(key);
                    edges.len() - 1
                });
                t10[4 + e] = n_corner + id;
            }
            out.push(t10);
        }
        Topology {
            n_corner,
            offsets: vec![[0.0; 3]; edges.len()],
            edges,
            tets: out,
            edge_of,
        }
    }

    /// Places the mid nodes of the edges in `edge_nodes` (corner pair, coordinates) at
    /// those coordinates for the corner coordinates `corner`: each keeps its offset from
    /// its edge's midpoint when the corners move ([`Topology::lift`]), a constant, so the
    /// derivatives with respect to the corners are those of straight edges. Edges not
    /// in the mesh are ignored.
    pub fn curve(&mut self, corner: &[[f64; 3]], edge_nodes: &[([usize; 2], [f64; 3])]) {
        for ([a, b], p) in edge_nodes {
            if let Some(&e) = self.edge_of.get(&[*a.min(b), *a.max(b)]) {
                self.offsets[e] = [0, 1, 2].map(|d| p[d] - 0.5 * (corner[*a][d] + corner[*b][d]));
            }
        }
    }

    /// Total number of nodes (corners and mid-edge nodes).
    pub fn n_nodes(&self) -> usize {
        self.n_corner + self.edges.len()
    }

    /// The mid node of the edge `a`-`b`, if it is an edge of the mesh.
    pub fn mid(&self, a: usize, b: usize) -> Option<usize> {
        self.edge_of
            .get(&[a.min(b), a.max(b)])
            .map(|&e| self.n_corner + e)
    }

    /// The 6-node triangle of a corner triangle (mid nodes on 0-1, 1-2, 2-0).
    pub fn triangle(&self, t: &[usize; 3]) -> Option<[usize; 6]> {
        Some([
            t[0],
            t[1],
            t[2],
            self.mid(t[0], t[1])?,
            self.mid(t[1], t[2])?,
            self.mid(t[2], t[0])?,
        ])
    }

    /// Coordinates of all nodes (node-major, 3 per node) from the corner coordinates:
    /// each mid node at the mean of its edge's ends plus its offset ([`Topology::curve`]).
    pub fn lift(&self, corner: &[f64]) -> Vec<f64> {
        let mut x = Vec::with_capacity(3 * self.n_nodes());
        x.extend_from_slice(&corner[..3 * self.n_corner]);
        for (&[a, b], off) in self.edges.iter().zip(&self.offsets) {
            for i in 0..3 {
                x.push(0.5 * (corner[3 * a + i] + corner[3 * b + i]) + off[i]);
            }
        }
        x
    }

    /// The derivative of [`Topology::lift`] along a tangent of the corner coordinates:
    /// each mid node's tangent the mean of its edge's ends' (the offsets are constants).
    pub fn lift_tangent(&self, dcorner: &[f64]) -> Vec<f64> {
        let mut x = Vec::with_capacity(3 * self.n_nodes());
        x.extend_from_slice(&dcorner[..3 * self.n_corner]);
        for &[a, b] in &self.edges {
            for i in 0..3 {
                x.push(0.5 * (dcorner[3 * a + i] + dcorner[3 * b + i]));
            }
        }
        x
    }

    /// The transpose of [`Topology::lift`]: a gradient on all nodes onto the corners.
    pub fn reduce(&self, full: &[f64]) -> Vec<f64> {
        let mut g = full[..3 * self.n_corner].to_vec();
        for (e, &[a, b]) in self.edges.iter().enumerate() {
            for i in 0..3 {
                let v = 0.5 * full[3 * (self.n_corner + e) + i];
                g[3 * a + i] += v;
                g[3 * b + i] += v;
            }
        }
        g
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rules_integrate_their_degrees_exactly() {
        // Tetrahedron: ∫ L_0^a L_1^b L_2^c L_3^d = a! b! c! d! 3! / (a+b+c+d+3)! / 6.
        let r = tet_rule();
        let f = |n: u32| (1..=n).map(f64::from).product::<f64>();
        // Barycentrics from the shape functions: L_i = N_i + sum_{edges at i} N_e / 2.
        let bary4 = |p: &TetPoint| -> [f64; 4] {
            std::array::from_fn(|i| {
                p.n[i]
                    + TET_EDGES
                        .iter()
                        .enumerate()
                        .filter(|(_, e)| e.contains(&i))
                        .map(|(k, _)| 0.5 * p.n[4 + k])
                        .sum::<f64>()
            })
        };
        for e in [
            [0u32, 0, 0, 0],
            [1, 0, 0, 0],
            [2, 0, 0, 0],
            [1, 1, 0, 0],
            [0, 1, 0, 1],
        ] {
            let q: f64 = r
                .iter()
                .map(|p| {
                    let l = bary4(p);
                    p.w * (0..4).map(|i| l[i].powi(e[i] as i32)).product::<f64>()
                })
                .sum();
            let exact =
                e.iter().map(|&k| f(k)).product::<f64>() * 6.0 / f(e.iter().sum::<u32>() + 3) / 6.0;
            assert!((q - exact).abs() <= 1e-15, "{e:?}: {q} vs {exact}");
        }
        // Shape functions: partition of unity, derivatives sum to zero, at every point.
        for p in &r {
            assert!((p.n.iter().sum::<f64>() - 1.0).abs() < 1e-14);
            for k in 0..3 {
                assert!(p.dn.iter().map(|d| d[k]).sum::<f64>().abs() < 1e-14);
            }
        }
        // Triangle: ∫ L_0^a L_1^b L_2^c = a! b! c! 2! / (a+b+c+2)! / 2, up to degree 4.
        let t = tri_rule();
        for e in [
            [0u32, 0, 0],
            [1, 0, 0],
            [2, 1, 0],
            [4, 0, 0],
            [2, 2, 0],
            [2, 1, 1],
            [3, 1, 0],
        ] {
            let q: f64 = t
                .iter()
                .map(|p| {
                    let l = bary(p);
                    p.w * (0..3).map(|i| l[i].powi(e[i] as i32)).product::<f64>()
                })
                .sum();
            let exact =
                e.iter().map(|&k| f(k)).product::<f64>() * 2.0 / f(e.iter().sum::<u32>() + 2) / 2.0;
            assert!((q - exact).abs() <= 1e-15, "{e:?}: {q} vs {exact}");
        }
    }

    /// Barycentric coordinates of a triangle point from its shape functions:
    /// `N_i + (N_ij + N_ik) / 2 = L_i (2 L_i - 1) + 2 L_i (1 - L_i) = L_i`.
    fn bary(p: &TriPoint) -> [f64; 3] {
        [
            p.n[0] + 0.5 * (p.n[3] + p.n[5]),
            p.n[1] + 0.5 * (p.n[3] + p.n[4]),
            p.n[2] + 0.5 * (p.n[4] + p.n[5]),
        ]
    }

    #[test]
    fn face_kernels_match_finite_differences() {
        let rule = tri_rule();
        let mut x = [[0.0; 3]; 6];
        let c = [[0.0, 0.0, 0.0], [1.0, 0.1, 0.2], [0.2, 0.9, -0.1]];
        x[..3].copy_from_slice(&c);
        for (e, (i, j)) in [(0usize, 1usize), (1, 2), (2, 0)].into_iter().enumerate() {
            for d in 0..3 {
                // Curved: mid nodes off the chord.
                x[3 + e][d] =
                    0.5 * (c[i][d] + c[j][d]) + 0.03 * (d as f64 + 1.0) * (e as f64 - 1.0);
            }
        }
        // Flat straight triangle: ∫ N_a n is a/3 on the mid nodes and 0 on the corners.
        let mut flat = x;
        for (e, (i, j)) in [(0usize, 1usize), (1, 2), (2, 0)].into_iter().enumerate() {
            for d in 0..3 {
                flat[3 + e][d] = 0.5 * (c[i][d] + c[j][d]);
            }
        }
        let a = kernel::area_vector(&c);
        let fl = face_load(&flat, &rule);
        for k in 0..6 {
            for d in 0..3 {
                let want = if k < 3 { 0.0 } else { a[d] / 3.0 };
                assert!((fl[k][d] - want).abs() < 1e-15, "{k} {d}");
            }
        }
        let dx: [[f64; 3]; 6] =
            std::array::from_fn(|a| std::array::from_fn(|d| ((a * 3 + d) as f64 * 0.37).sin()));
        let lm: [[f64; 3]; 6] =
            std::array::from_fn(|a| std::array::from_fn(|d| ((a * 5 + d) as f64 * 0.71).cos()));
        let h = 1e-6;
        let shift = |s: f64| -> [[f64; 3]; 6] {
            std::array::from_fn(|a| std::array::from_fn(|d| x[a][d] + s * dx[a][d]))
        };
        let (fp, fm) = (face_load(&shift(h), &rule), face_load(&shift(-h), &rule));
        let jv = face_jvp(&x, &dx, &rule);
        let mut k = [0.0; 324];
        face_tangent(&x, 1.0, &rule, &mut k);
        for a in 0..6 {
            for i in 0..3 {
                let fd = (fp[a][i] - fm[a][i]) / (2.0 * h);
                let kv: f64 = (0..18)
                    .map(|c| k[(3 * a + i) * 18 + c] * dx[c / 3][c % 3])
                    .sum();
                assert!(
                    (fd - jv[a][i]).abs() < 1e-8,
                    "jvp {a} {i}: {fd} {}",
                    jv[a][i]
                );
                assert!((fd - kv).abs() < 1e-8, "tangent {a} {i}: {fd} {kv}");
            }
        }
        let (val, g) = face_vjp(&x, &lm, &rule);
        let f0 = face_load(&x, &rule);
        let direct: f64 = (0..6).map(|a| super::super::mesh::dot(lm[a], f0[a])).sum();
        assert!((val - direct).abs() < 1e-14);
        let lhs: f64 = (0..6).map(|a| super::super::mesh::dot(lm[a], jv[a])).sum();
        let rhs: f64 = (0..6).map(|a| super::super::mesh::dot(g[a], dx[a])).sum();
        assert!((lhs - rhs).abs() < 1e-13, "{lhs} {rhs}");
    }
}
