//! Outputs and their derivatives: the bending angle, the pressure work, stresses and Piola stresses.

use super::*;

impl Problem {
    /// Bending angle: the rotation about +y of the front end face (max x) minus that of
    /// the back end face, each the best-fit (Procrustes) rotation of its nodes in the
    /// x-z plane. With `grad`, also d/du and d/dX (full vectors, added).
    pub fn bending_angle(
        &self,
        x: &[f64],
        u: &[f64],
        mut grad: Option<(&mut [f64], &mut [f64], f64)>,
    ) -> f64 {
        let mut total = 0.0;
        for (sign, set) in [(1.0, &self.end_faces.1), (-1.0, &self.end_faces.0)] {
            if set.is_empty() {
                continue;
            }
            let n = set.len() as f64;
            let mut mx = [0.0; 3];
            let mut mc = [0.0; 3];
            for &k in set {
                for i in 0..3 {
                    mx[i] += x[3 * k + i] / n;
                    mc[i] += (x[3 * k + i] + u[3 * k + i]) / n;
                }
            }
            let (mut sv, mut cv) = (0.0, 0.0);
            for &k in set {
                let r0x = x[3 * k] - mx[0];
                let r0z = x[3 * k + 2] - mx[2];
                let rx = x[3 * k] + u[3 * k] - mc[0];
                let rz = x[3 * k + 2] + u[3 * k + 2] - mc[2];
                sv += r0z * rx - r0x * rz;
                cv += r0x * rx + r0z * rz;
            }
            total += sign * sv.atan2(cv);
            if let Some((gu, gx, w)) = grad.as_mut() {
                let d = sv * sv + cv * cv;
                let (ds, dc) = (*w * sign * cv / d, -*w * sign * sv / d);
                for &k in set {
                    let r0x = x[3 * k] - mx[0];
                    let r0z = x[3 * k + 2] - mx[2];
                    let rx = x[3 * k] + u[3 * k] - mc[0];
                    let rz = x[3 * k + 2] + u[3 * k + 2] - mc[2];
                    gu[3 * k] += ds * r0z + dc * r0x;
                    gu[3 * k + 2] += -ds * r0x + dc * r0z;
                    gx[3 * k] += ds * (r0z - rz) + dc * (r0x + rx);
                    gx[3 * k + 2] += ds * (rx - r0x) + dc * (r0z + rz);
                }
            }
        }
        total
    }

    /// Forward-mode change of the bending angle.
    pub fn bending_angle_jvp(&self, x: &[f64], u: &[f64], du: &[f64], dx: Option<&[f64]>) -> f64 {
        let mut gu = vec![0.0; 3 * self.n_nodes];
        let mut gx = vec![0.0; 3 * self.n_nodes];
        self.bending_angle(x, u, Some((&mut gu, &mut gx, 1.0)));
        dotv(&gu, du) + dx.map_or(0.0, |d| dotv(&gx, d))
    }

    /// Applied work `W = -sum_faces s p (mean of u) · a(x + u)` (positive when the
    /// pressure pushes the walls out of the chambers); with `grad`, adds `w dW/du`,
    /// `w dW/dX` and returns `dW/dp` as the second value.
    pub fn work(
        &self,
        x: &[f64],
        u: &[f64],
        p: f64,
        mut grad: Option<(&mut [f64], &mut [f64], f64)>,
    ) -> (f64, f64) {
        if let Some(q) = &self.quad {
            return self.work_p2(q, x, u, p, grad);
        }
        let mut wsum = 0.0;
        let mut dwdp = 0.0;
        for f in 0..self.faces.len() {
            let (tri, s) = self.faces[f];
            let xf = self.face_x(x, u, f);
            let a = kernel::area_vector(&xf);
            let mut ub = [0.0; 3];
            for &n in &tri {
                for i in 0..3 {
                    ub[i] += u[3 * n + i] / 3.0;
                }
            }
            let ua = super::super::mesh::dot(ub, a);
            wsum += -s * p * ua;
            dwdp += -s * ua;
            if let Some((gu, gx, w)) = grad.as_mut() {
                let wv = kernel::edge_w(&xf);
                for j in 0..3 {
                    let c = super::super::mesh::cross(ub, wv[j]);
                    for i in 0..3 {
                        let shape = -s * p * 0.5 * c[i];
                        gu[3 * tri[j] + i] += *w * (shape - s * p * a[i] / 3.0);
                        gx[3 * tri[j] + i] += *w * shape;
                    }
                }
            }
        }
        (wsum, dwdp)
    }

    /// Forward-mode change of the work.
    pub fn work_jvp(
        &self,
        x: &[f64],
        u: &[f64],
        p: f64,
        du: &[f64],
        dx: Option<&[f64]>,
        dp: f64,
    ) -> f64 {
        let mut gu = vec![0.0; 3 * self.n_nodes];
        let mut gx = vec![0.0; 3 * self.n_nodes];
        let (_, dwdp) = self.work(x, u, p, Some((&mut gu, &mut gx, 1.0)));
        dotv(&gu, du) + dx.map_or(0.0, |d| dotv(&gx, d)) + dwdp * dp
    }

    /// Per-element Cauchy stress (row-major 3x3) and strain energy density at `u`.
    pub fn stresses(
        &self,
        x: &[f64],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
    ) -> FemResult<Vec<([f64; 9], f64)>> {
        let cell = |s: &kernel::State| {
            let c = s.cauchy();
            let mut o = [0.0; 9];
            for i in 0..3 {
                for j in 0..3 {
                    o[3 * i + j] = c[i][j];
                }
            }
            (o, s.energy())
        };
        if let Some(q) = &self.quad {
            // Quadratic elements: the volume-weighted means over the integration points.
            let Geos::Quadratic(geo) = self.geometries(x)? else {
                unreachable!("a quadratic problem has quadratic geometries")
            };
            let st = self
                .states10(q, &geo, u, mu, lam)
                .ok_or_else(|| FemError::numerical("an element is inverted"))?;
            return Ok(st
                .iter()
                .zip(&geo)
                .map(|(s, g)| {
                    let v: f64 = g.iter().map(|g| g.v0).sum();
                    let mut o = ([0.0; 9], 0.0);
                    for k in 0..NQ {
                        let (c, w) = cell(&s[k]);
                        let f = g[k].v0 / v;
                        for i in 0..9 {
                            o.0[i] += f * c[i];
                        }
                        o.1 += f * w;
                    }
                    o
                })
                .collect());
        }
        let geo = self.linear_geometries(x)?;
        let st = self
            .states(&geo, u, mu, lam)
            .ok_or_else(|| FemError::numerical("an element is inverted"))?;
        Ok(st.iter().map(cell).collect())
    }

    /// First Piola-Kirchhoff stress of element `e` (for validation tests).
    pub fn piola(
        &self,
        x: &[f64],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        e: usize,
    ) -> Option<kernel::M3> {
        if let Some(q) = &self.quad {
            // Quadratic elements: the volume-weighted mean over the integration points.
            let g = p2::geometry(&Self::elem_u10(q, x, e), &q.rule)?;
            let ue = Self::elem_u10(q, u, e);
            let m = self.material[e];
            let v: f64 = g.iter().map(|g| g.v0).sum();
            let mut out = [[0.0; 3]; 3];
            for gk in &g {
                let pk = kernel::state(gk, &ue, mu[m], lam[m])?.p;
                for i in 0..3 {
                    for j in 0..3 {
                        out[i][j] += gk.v0 / v * pk[i][j];
                    }
                }
            }
            return Some(out);
        }
        let t = self.tets[e].map(|n| node_of(x, n));
        let geo = kernel::geometry(&t)?;
        let m = self.material[e];
        kernel::state(&geo, &self.elem_u(u, e), mu[m], lam[m]).map(|s| s.p)
    }

    /// `W = -sum_faces s p ∫ u · n dξ dη` on the quadratic faces, as [`Problem::work`].
    pub(super) fn work_p2(
        &self,
        q: &Quadratic,
        x: &[f64],
        u: &[f64],
        p: f64,
        mut grad: Option<(&mut [f64], &mut [f64], f64)>,
    ) -> (f64, f64) {
        let mut wsum = 0.0;
        let mut dwdp = 0.0;
        for f in 0..q.faces.len() {
            let s = self.faces[f].1;
            let nodes = q.faces[f];
            let xf = Self::face_x6(q, x, u, f);
            // ∫ u · n and its gradient with respect to the positions, ∫ u × v_b.
            let (un, g) = p2::face_vjp(&xf, &nodes.map(|n| node_of(u, n)), &q.frule);
            wsum += -s * p * un;
            dwdp += -s * un;
            if let Some((gu, gx, w)) = grad.as_mut() {
                let load = p2::face_load(&xf, &q.frule);
                for (b, &n) in nodes.iter().enumerate() {
                    for i in 0..3 {
                        let shape = -s * p * g[b][i];
                        gu[3 * n + i] += *w * (shape - s * p * load[b][i]);
                        gx[3 * n + i] += *w * shape;
                    }
                }
            }
        }
        (wsum, dwdp)
    }
}
