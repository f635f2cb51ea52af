//! Dead loads. Body forces (per unit reference volume, one vector per material, such as
//! the weight `rho g`): nodal loads `f_a = t b_m ∫ N_a dV0` (t the load factor of the
//! prescribed values), with derivatives with respect to the node coordinates through the
//! element volumes (`∂(N_a dV0)/∂X_b = N_a dV0 G_b` at each integration point). Surface
//! tractions (per unit reference area, on tagged faces): `f_a = t τ ∫ N_a dA0`, with
//! `dA0 = |X_ξ × X_η| dξ dη` and `∂|X_ξ × X_η|/∂X_b = N_b,ξ (X_η × n) + N_b,η (n × X_ξ)`.
//! Neither adds stiffness.

use super::*;

impl Problem {
    /// Calls `f(nodes, N, G, dV0, b)` for every integration point of every element
    /// (`N` and `G` the shape-function values and gradients there, `b` the element's
    /// body force); nothing when no body force is set.
    fn for_each_body_point(
        &self,
        geo: &Geos,
        mut f: impl FnMut(&[usize], &[f64], &[[f64; 3]], f64, [f64; 3]),
    ) {
        if self.body.is_empty() {
            return;
        }
        let body = |e: usize| self.body.get(self.material[e]).copied().unwrap_or([0.0; 3]);
        match (geo, &self.quad) {
            (Geos::Linear(g), _) => {
                for (e, t) in self.tets.iter().enumerate() {
                    f(t, &[0.25; 4], &g[e].g, g[e].v0, body(e));
                }
            }
            (Geos::Quadratic(g), Some(q)) => {
                for (e, t) in q.topo.tets.iter().enumerate() {
                    for (pt, geo) in q.rule.iter().zip(&g[e]) {
                        f(t, &pt.n, &geo.g, geo.v0, body(e));
                    }
                }
            }
            (Geos::Quadratic(_), None) => {}
        }
    }

    /// Subtracts the nodal body loads at load factor `t` from `f` (the residual's
    /// external part: `R = f_int - f_ext`).
    pub(super) fn add_body_loads(&self, geo: &Geos, t: f64, f: &mut [f64]) {
        if t == 0.0 {
            return;
        }
        self.for_each_body_point(geo, |nodes, n, _, v0, b| {
            for (a, &node) in nodes.iter().enumerate() {
                for i in 0..3 {
                    f[3 * node + i] -= t * b[i] * n[a] * v0;
                }
            }
        });
    }

    /// Adds `∂(λ · R_body)/∂X` to `gx` (at load factor 1).
    pub(super) fn body_vjp(&self, x: &[f64], lm: &[f64], gx: &mut [f64]) -> FemResult<()> {
        if self.body.is_empty() {
            return Ok(());
        }
        self.for_each_body_point(&self.geometries(x)?, |nodes, n, g, v0, b| {
            // λ · f over this point: Σ_a N_a (λ_a · b) dV0.
            let s: f64 = nodes
                .iter()
                .enumerate()
                .map(|(a, &node)| n[a] * (0..3).map(|i| lm[3 * node + i] * b[i]).sum::<f64>())
                .sum();
            for (c, &node) in nodes.iter().enumerate() {
                for i in 0..3 {
                    gx[3 * node + i] -= s * v0 * g[c][i];
                }
            }
        });
        Ok(())
    }

    /// Adds the change of `R_body` along the node-coordinate change `dx` to `dr` (at
    /// load factor 1).
    pub(super) fn body_jvp(&self, x: &[f64], dx: &[f64], dr: &mut [f64]) -> FemResult<()> {
        if self.body.is_empty() {
            return Ok(());
        }
        self.for_each_body_point(&self.geometries(x)?, |nodes, n, g, v0, b| {
            // d(dV0) = dV0 Σ_c G_c · dX_c.
            let div: f64 = nodes
                .iter()
                .enumerate()
                .map(|(c, &node)| (0..3).map(|i| g[c][i] * dx[3 * node + i]).sum::<f64>())
                .sum();
            for (a, &node) in nodes.iter().enumerate() {
                for i in 0..3 {
                    dr[3 * node + i] -= b[i] * n[a] * v0 * div;
                }
            }
        });
        Ok(())
    }
}

/// The corner-node triangle point of a linear face (its one exact point).
fn linear_face_point() -> TriPoint {
    let mut q = p2::tri_rule()[0];
    q.n = [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0, 0.0, 0.0, 0.0];
    q.dxi = [-1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
    q.deta = [-1.0, 0.0, 1.0, 0.0, 0.0, 0.0];
    q.w = 0.5;
    q
}

impl Problem {
    /// Calls `f(nodes, point, |X_ξ × X_η|, ∂|X_ξ × X_η|/∂X_b for each node, τ)` for every
    /// integration point of every traction face (3 corner nodes and the one exact point
    /// of a linear face, or 6 nodes and the 6-point rule of a quadratic one).
    fn for_each_traction_point(
        &self,
        x: &[f64],
        mut f: impl FnMut(&[usize], &TriPoint, f64, &[[f64; 3]], [f64; 3]),
    ) {
        use super::super::mesh::{cross, dot};
        let linear = [linear_face_point()];
        let rule: &[TriPoint] = self.quad.as_ref().map_or(&linear[..], |q| &q.frule[..]);
        for &(tri, tau) in &self.tractions {
            let six;
            let nodes: &[usize] = match &self.quad {
                None => &tri,
                Some(q) => match q.topo.triangle(&tri) {
                    Some(t) => {
                        six = t;
                        &six
                    }
                    None => continue,
                },
            };
            for q in rule {
                let (mut xs, mut xe) = ([0.0; 3], [0.0; 3]);
                for (a, &m) in nodes.iter().enumerate() {
                    for i in 0..3 {
                        xs[i] += x[3 * m + i] * q.dxi[a];
                        xe[i] += x[3 * m + i] * q.deta[a];
                    }
                }
                let c = cross(xs, xe);
                let j = dot(c, c).sqrt();
                let n = c.map(|v| v / j.max(f64::MIN_POSITIVE));
                let (u, w) = (cross(xe, n), cross(n, xs));
                let grad: Vec<[f64; 3]> = (0..nodes.len())
                    .map(|k| [0, 1, 2].map(|i| q.dxi[k] * u[i] + q.deta[k] * w[i]))
                    .collect();
                f(nodes, q, j, &grad, tau);
            }
        }
    }

    /// Subtracts the traction loads at load factor `t` from `f`.
    pub(super) fn add_traction_loads(&self, x: &[f64], t: f64, f: &mut [f64]) {
        if t == 0.0 {
            return;
        }
        self.for_each_traction_point(x, |nodes, q, j, _, tau| {
            for (a, &m) in nodes.iter().enumerate() {
                for i in 0..3 {
                    f[3 * m + i] -= t * tau[i] * q.n[a] * q.w * j;
                }
            }
        });
    }

    /// Adds `∂(λ · R_traction)/∂X` to `gx` (at load factor 1).
    pub(super) fn traction_vjp(&self, x: &[f64], lm: &[f64], gx: &mut [f64]) {
        self.for_each_traction_point(x, |nodes, q, _, grad, tau| {
            let s: f64 = nodes
                .iter()
                .enumerate()
                .map(|(a, &m)| q.n[a] * (0..3).map(|i| lm[3 * m + i] * tau[i]).sum::<f64>())
                .sum();
            for (&m, g) in nodes.iter().zip(grad) {
                for i in 0..3 {
                    gx[3 * m + i] -= s * q.w * g[i];
                }
            }
        });
    }

    /// Adds the change of `R_traction` along `dx` to `dr` (at load factor 1).
    pub(super) fn traction_jvp(&self, x: &[f64], dx: &[f64], dr: &mut [f64]) {
        self.for_each_traction_point(x, |nodes, q, _, grad, tau| {
            let dj: f64 = nodes
                .iter()
                .zip(grad)
                .map(|(&m, g)| (0..3).map(|i| g[i] * dx[3 * m + i]).sum::<f64>())
                .sum();
            for (a, &m) in nodes.iter().enumerate() {
                for i in 0..3 {
                    dr[3 * m + i] -= tau[i] * q.n[a] * q.w * dj;
                }
            }
        });
    }
}
