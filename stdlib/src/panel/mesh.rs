//! Structured quadrilateral surface meshes in the layout of the panel operators
//! (`[n_around + 1, n_along, 3]`, row-major; see `docs/stdlib-panel.md`): a sphere, a
//! prolate spheroid and a rectangular wing with a sharp trailing edge (also a proxy of
//! the robot body: a slender closed body whose trailing edge is the tail tip).
//!
//! Normals `∂X/∂i × ∂X/∂j` point outward in every generated mesh.

use std::f64::consts::PI;

/// A structured surface mesh: node `(i, j)` is at `nodes[(i * n_along + j) * 3 ..]`.
#[derive(Clone, Debug)]
pub struct Mesh {
    /// Panels around (the node rows are `n_around + 1`; row `n_around` repeats row 0).
    pub n_around: usize,
    /// Nodes along.
    pub n_along: usize,
    /// Node coordinates, `(n_around + 1) * n_along * 3` values.
    pub nodes: Vec<f64>,
}

impl Mesh {
    /// Node `(i, j)`.
    pub fn node(&self, i: usize, j: usize) -> [f64; 3] {
        let k = (i * self.n_along + j) * 3;
        [self.nodes[k], self.nodes[k + 1], self.nodes[k + 2]]
    }

    /// Applies `f` to every node.
    pub fn map(&self, f: impl Fn([f64; 3]) -> [f64; 3]) -> Mesh {
        let mut m = self.clone();
        for c in m.nodes.chunks_exact_mut(3) {
            let p = f([c[0], c[1], c[2]]);
            c.copy_from_slice(&p);
        }
        m
    }
}

/// An ellipsoid of revolution about x with semi-axes `a` (along x) and `b`: `n_around`
/// panels in longitude, `n_along` nodes in latitude from the `-x` pole to the `+x` pole
/// (both poles collapsed). `a = b` is a sphere.
pub fn spheroid(a: f64, b: f64, n_around: usize, n_along: usize) -> Mesh {
    let mut nodes = Vec::with_capacity((n_around + 1) * n_along * 3);
    for i in 0..=n_around {
        let phi = 2.0 * PI * (i % n_around) as f64 / n_around as f64;
        for j in 0..n_along {
            let th = PI * (1.0 - j as f64 / (n_along - 1) as f64);
            let (s, c) = if j == 0 {
                (0.0, -1.0)
            } else if j == n_along - 1 {
                (0.0, 1.0)
            } else {
                th.sin_cos()
            };
            nodes.extend_from_slice(&[a * c, b * s * phi.cos(), b * s * phi.sin()]);
        }
    }
    Mesh {
        n_around,
        n_along,
        nodes,
    }
}

/// Half thickness of a NACA 4-digit symmetric section with a closed trailing edge, at
/// `xi` in `[0, 1]` from the leading edge, for thickness ratio `t`.
pub fn naca_half_thickness(t: f64, xi: f64) -> f64 {
    5.0 * t
        * (0.2969 * xi.max(0.0).sqrt() - 0.1260 * xi - 0.3516 * xi * xi + 0.2843 * xi.powi(3)
            - 0.1036 * xi.powi(4))
}

/// A rectangular wing: leading edge on `x = 0`, trailing edge on `x = -chord` (it flies
/// toward `+x`), span along `y` in `[-span/2, span/2]`, thickness along `z` (NACA 00xx of
/// ratio `t`, scaled by `sqrt(1 - η⁴)` with `η = 2y/span` so that both tips close on the
/// chord line). `n_around` (even) panels around from the trailing edge over the upper
/// side (`z > 0`) to the leading edge and back over the lower side; `n_along` nodes
/// along the span with cosine spacing.
pub fn wing(chord: f64, span: f64, t: f64, n_around: usize, n_along: usize) -> Mesh {
    let mut nodes = Vec::with_capacity((n_around + 1) * n_along * 3);
    for i in 0..=n_around {
        let psi = 2.0 * PI * i as f64 / n_around as f64;
        let xi = 0.5 * (1.0 + psi.cos()); // 1 at the TE, 0 at the LE
        let xi = if i == 0 || i == n_around { 1.0 } else { xi };
        let side = if 2 * i < n_around { 1.0 } else { -1.0 };
        for j in 0..n_along {
            let eta = -(PI * j as f64 / (n_along - 1) as f64).cos();
            let eta = if j == 0 {
                -1.0
            } else if j == n_along - 1 {
                1.0
            } else {
                eta
            };
            let f = (1.0 - eta.powi(4)).max(0.0).sqrt();
            let z = if 2 * i == n_around {
                0.0
            } else {
                side * f * chord * naca_half_thickness(t, xi)
            };
            nodes.extend_from_slice(&[-chord * xi, 0.5 * span * eta, z]);
        }
    }
    Mesh {
        n_around,
        n_along,
        nodes,
    }
}
