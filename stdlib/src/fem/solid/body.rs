//! Dead loads. Body forces (per unit reference volume, one vector per material, such as
//! the weight `rho g`): nodal loads `f_a = t b_m ∫ N_a dV0` (t the load factor of the
//! prescribed values), with derivatives with respect to the node coordinates through the
//! element volumes (`∂(N_a dV0)/∂X_b = N_a dV0 G_b` at each integration point). Surface
//! tractions (per unit reference area, on tagged faces): `f_a = t τ ∫ N_a dA0`, with
//! `dA0 = |X_ξ × X_η| dξ dη` and `∂|X_ξ × X_η|/∂X_b = N_b,ξ (X_η × n) + N_b,η (n × X_ξ)`.
//! Neither adds stiffness.

use super::*;

/// Shape-function values at the integration points of element `e`'s geometry: `1/4` at
/// the one point of a linear tetrahedron, the quadratic rule's values otherwise.
fn shape_values(q: Option<&Quadratic>) -> Vec<Vec<f64>> {
    match q {
        None => vec![vec![0.25; 4]],
        Some(q) => q.rule.iter().map(|pt| pt.n.to_vec()).collect(),
    }
}

/// One integration point of an element: its shape-function gradients `G_a` and its
/// weight `dV0`.
type Point<'g> = (&'g [[f64; 3]], f64);

impl Problem {
    /// The body-force vector of element `e` (zero when none is set).
    fn body_of(&self, e: usize) -> [f64; 3] {
        self.body.get(self.material[e]).copied().unwrap_or([0.0; 3])
    }

    /// The nodes of element `e` and its integration-point geometries `(G_a, dV0)`.
    fn body_points<'g>(&self, geo: &'g Geos, e: usize) -> (Vec<usize>, Vec<Point<'g>>) {
        match (geo, &self.quad) {
            (Geos::Linear(g), _) => (self.tets[e].to_vec(), vec![(&g[e].g[..], g[e].v0)]),
            (Geos::Quadratic(g), Some(q)) => (
                q.topo.tets[e].to_vec(),
                g[e].iter().map(|p| (&p.g[..], p.v0)).collect(),
            ),
            (Geos::Quadratic(_), None) => (Vec::new(), Vec::new()),
        }
    }

    /// Subtracts the nodal body loads at load factor `t` from `f` (the residual's
    /// external part: `R = f_int - f_ext`).
    pub(super) fn add_body_loads(&self, geo: &Geos, t: f64, f: &mut [f64]) {
        if self.body.is_empty() || t == 0.0 {
            return;
        }
        let n = shape_values(self.quad.as_ref());
        for e in 0..self.tets.len() {
            let b = self.body_of(e);
            let (nodes, pts) = self.body_points(geo, e);
            for (k, (_, v0)) in pts.iter().enumerate() {
                for (a, &node) in nodes.iter().enumerate() {
                    for i in 0..3 {
                        f[3 * node + i] -= t * b[i] * n[k][a] * v0;
                    }
                }
            }
        }
    }

    /// Adds `∂(λ · R_body)/∂X` to `gx` (at load factor 1).
    pub(super) fn body_vjp(&self, x: &[f64], lm: &[f64], gx: &mut [f64]) -> FemResult<()> {
        if self.body.is_empty() {
            return Ok(());
        }
        let geo = self.geometries(x)?;
        let n = shape_values(self.quad.as_ref());
        for e in 0..self.tets.len() {
            let b = self.body_of(e);
            let (nodes, pts) = self.body_points(&geo, e);
            for (k, (g, v0)) in pts.iter().enumerate() {
                // λ · f over this point: Σ_a N_a (λ_a · b) dV0.
                let s: f64 = nodes
                    .iter()
                    .enumerate()
                    .map(|(a, &node)| {
                        n[k][a] * (0..3).map(|i| lm[3 * node + i] * b[i]).sum::<f64>()
                    })
                    .sum();
                for (c, &node) in nodes.iter().enumerate() {
                    for i in 0..3 {
                        gx[3 * node + i] -= s * v0 * g[c][i];
                    }
                }
            }
        }
        Ok(())
    }

    /// Adds the change of `R_body` along the node-coordinate change `dx` to `dr` (at
    /// load factor 1).
    pub(super) fn body_jvp(&self, x: &[f64], dx: &[f64], dr: &mut [f64]) -> FemResult<()> {
        if self.body.is_empty() {
            return Ok(());
        }
        let geo = self.geometries(x)?;
        let n = shape_values(self.quad.as_ref());
        for e in 0..self.tets.len() {
            let b = self.body_of(e);
            let (nodes, pts) = self.body_points(&geo, e);
            for (k, (g, v0)) in pts.iter().enumerate() {
                // d(dV0) = dV0 Σ_c G_c · dX_c.
                let div: f64 = nodes
                    .iter()
                    .enumerate()
                    .map(|(c, &node)| (0..3).map(|i| g[c][i] * dx[3 * node + i]).sum::<f64>())
                    .sum();
                for (a, &node) in nodes.iter().enumerate() {
                    for i in 0..3 {
                        dr[3 * node + i] -= b[i] * n[k][a] * v0 * div;
                    }
                }
            }
        }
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
    /// The nodes of traction face `f` (3 or 6) and its integration points.
    fn traction_points(&self, f: usize) -> (Vec<usize>, Vec<TriPoint>) {
        let tri = self.tractions[f].0;
        match &self.quad {
            None => (tri.to_vec(), vec![linear_face_point()]),
            Some(q) => (
                q.topo
                    .triangle(&tri)
                    .map(|t| t.to_vec())
                    .unwrap_or_default(),
                q.frule.to_vec(),
            ),
        }
    }

    /// `(X_ξ, X_η, n, |X_ξ × X_η|)` of a face point.
    fn face_frame(x: &[f64], nodes: &[usize], q: &TriPoint) -> ([f64; 3], [f64; 3], [f64; 3], f64) {
        let (mut xs, mut xe) = ([0.0; 3], [0.0; 3]);
        for (a, &n) in nodes.iter().enumerate() {
            for i in 0..3 {
                xs[i] += x[3 * n + i] * q.dxi[a];
                xe[i] += x[3 * n + i] * q.deta[a];
            }
        }
        let c = super::super::mesh::cross(xs, xe);
        let j = super::super::mesh::dot(c, c).sqrt();
        (xs, xe, c.map(|v| v / j.max(f64::MIN_POSITIVE)), j)
    }

    /// Subtracts the traction loads at load factor `t` from `f`.
    pub(super) fn add_traction_loads(&self, x: &[f64], t: f64, f: &mut [f64]) {
        if t == 0.0 {
            return;
        }
        for (k, (_, tau)) in self.tractions.iter().enumerate() {
            let (nodes, pts) = self.traction_points(k);
            for q in &pts {
                let (_, _, _, j) = Self::face_frame(x, &nodes, q);
                for (a, &n) in nodes.iter().enumerate() {
                    for i in 0..3 {
                        f[3 * n + i] -= t * tau[i] * q.n[a] * q.w * j;
                    }
                }
            }
        }
    }

    /// `∂|X_ξ × X_η|/∂X_b` at a face point, for each of its nodes.
    fn area_gradient(
        nodes: &[usize],
        q: &TriPoint,
        xs: [f64; 3],
        xe: [f64; 3],
        n: [f64; 3],
    ) -> Vec<[f64; 3]> {
        use super::super::mesh::cross;
        let (a, b) = (cross(xe, n), cross(n, xs));
        (0..nodes.len())
            .map(|k| [0, 1, 2].map(|i| q.dxi[k] * a[i] + q.deta[k] * b[i]))
            .collect()
    }

    /// Adds `∂(λ · R_traction)/∂X` to `gx` (at load factor 1).
    pub(super) fn traction_vjp(&self, x: &[f64], lm: &[f64], gx: &mut [f64]) {
        for (k, (_, tau)) in self.tractions.iter().enumerate() {
            let (nodes, pts) = self.traction_points(k);
            for q in &pts {
                let (xs, xe, n, _) = Self::face_frame(x, &nodes, q);
                let s: f64 = nodes
                    .iter()
                    .enumerate()
                    .map(|(a, &m)| q.n[a] * (0..3).map(|i| lm[3 * m + i] * tau[i]).sum::<f64>())
                    .sum();
                for (b, g) in Self::area_gradient(&nodes, q, xs, xe, n).iter().enumerate() {
                    for i in 0..3 {
                        gx[3 * nodes[b] + i] -= s * q.w * g[i];
                    }
                }
            }
        }
    }

    /// Adds the change of `R_traction` along `dx` to `dr` (at load factor 1).
    pub(super) fn traction_jvp(&self, x: &[f64], dx: &[f64], dr: &mut [f64]) {
        for (k, (_, tau)) in self.tractions.iter().enumerate() {
            let (nodes, pts) = self.traction_points(k);
            for q in &pts {
                let (xs, xe, n, _) = Self::face_frame(x, &nodes, q);
                let dj: f64 = Self::area_gradient(&nodes, q, xs, xe, n)
                    .iter()
                    .enumerate()
                    .map(|(b, g)| (0..3).map(|i| g[i] * dx[3 * nodes[b] + i]).sum::<f64>())
                    .sum();
                for (a, &m) in nodes.iter().enumerate() {
                    for i in 0..3 {
                        dr[3 * m + i] -= tau[i] * q.n[a] * q.w * dj;
                    }
                }
            }
        }
    }
}
