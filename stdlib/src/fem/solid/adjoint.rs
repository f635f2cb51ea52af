//! Adjoint and tangent pieces of the residual (reverse and forward mode), linear and quadratic elements.

use super::*;

impl Problem {
    /// Reverse-mode partials of `λ · R` (λ full, zero at prescribed dofs) with respect to
    /// node coordinates (`gx`, added), material parameters (`gmu`, `glam`, added) and the
    /// pressure (returned).
    pub fn residual_vjp(
        &self,
        x: &[f64],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
        lm: &[f64],
        gx: &mut [f64],
        gmu: &mut [f64],
        glam: &mut [f64],
    ) -> FemResult<f64> {
        self.body_vjp(x, lm, gx)?;
        self.traction_vjp(x, lm, gx);
        if let Some(q) = &self.quad {
            return self.residual_vjp_p2(q, x, u, mu, lam, p, lm, gx, gmu, glam);
        }
        let geo = self.linear_geometries(x)?;
        let st = self
            .states(&geo, u, mu, lam)
            .ok_or_else(|| FemError::numerical("an element is inverted"))?;
        let parts: Vec<([[f64; 3]; 4], f64, f64)> = (0..self.tets.len())
            .into_par_iter()
            .map(|e| {
                let mut g = [[0.0; 3]; 4];
                let (a, b) = kernel::vjp(&geo[e], &st[e], &self.elem_u(lm, e), &mut g);
                (g, a, b)
            })
            .collect();
        for (e, (g, a, b)) in parts.iter().enumerate() {
            for k in 0..4 {
                for i in 0..3 {
                    gx[3 * self.tets[e][k] + i] += g[k][i];
                }
            }
            gmu[self.material[e]] += a;
            glam[self.material[e]] += b;
        }
        let mut gp = 0.0;
        for f in 0..self.faces.len() {
            let (tri, s) = self.faces[f];
            let xf = self.face_x(x, u, f);
            let a = kernel::area_vector(&xf);
            let w = kernel::edge_w(&xf);
            let mut big = [0.0; 3];
            for &n in &tri {
                for i in 0..3 {
                    big[i] += lm[3 * n + i];
                }
            }
            gp += s / 3.0 * super::super::mesh::dot(big, a);
            // d/dX_j of (s p / 3) Λ · a = (s p / 6) Λ × w_j
            for j in 0..3 {
                let c = super::super::mesh::cross(big, w[j]);
                for i in 0..3 {
                    gx[3 * tri[j] + i] += s * p / 6.0 * c[i];
                }
            }
        }
        Ok(gp)
    }

    /// Forward-mode change of the residual (all dofs) for perturbations of the node
    /// coordinates, material parameters and pressure.
    pub fn residual_jvp(
        &self,
        x: &[f64],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
        dx: Option<&[f64]>,
        dmu: Option<&[f64]>,
        dlam: Option<&[f64]>,
        dp: f64,
    ) -> FemResult<Vec<f64>> {
        if let Some(q) = &self.quad {
            let mut dr = self.residual_jvp_p2(q, x, u, mu, lam, p, dx, dmu, dlam, dp)?;
            if let Some(dx) = dx {
                self.body_jvp(x, dx, &mut dr)?;
                self.traction_jvp(x, dx, &mut dr);
            }
            return Ok(dr);
        }
        let geo = self.linear_geometries(x)?;
        let st = self
            .states(&geo, u, mu, lam)
            .ok_or_else(|| FemError::numerical("an element is inverted"))?;
        let zero = vec![0.0; 3 * self.n_nodes];
        let dxv = dx.unwrap_or(&zero);
        let parts: Vec<[[f64; 3]; 4]> = (0..self.tets.len())
            .into_par_iter()
            .map(|e| {
                let m = self.material[e];
                let mut dr = [[0.0; 3]; 4];
                kernel::jvp(
                    &geo[e],
                    &st[e],
                    &self.elem_u(dxv, e),
                    dmu.map_or(0.0, |d| d[m]),
                    dlam.map_or(0.0, |d| d[m]),
                    &mut dr,
                );
                dr
            })
            .collect();
        let mut r = vec![0.0; 3 * self.n_nodes];
        for (e, dr) in parts.iter().enumerate() {
            for k in 0..4 {
                for i in 0..3 {
                    r[3 * self.tets[e][k] + i] += dr[k][i];
                }
            }
        }
        for f in 0..self.faces.len() {
            let (tri, s) = self.faces[f];
            let xf = self.face_x(x, u, f);
            let a = kernel::area_vector(&xf);
            let w = kernel::edge_w(&xf);
            let mut da = [0.0; 3];
            for j in 0..3 {
                let c = super::super::mesh::cross(w[j], node_of(dxv, tri[j]));
                for i in 0..3 {
                    da[i] += 0.5 * c[i];
                }
            }
            for &n in &tri {
                for i in 0..3 {
                    r[3 * n + i] += s / 3.0 * (dp * a[i] + p * da[i]);
                }
            }
        }
        if let Some(dx) = dx {
            self.body_jvp(x, dx, &mut r)?;
            self.traction_jvp(x, dx, &mut r);
        }
        Ok(r)
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn residual_vjp_p2(
        &self,
        q: &Quadratic,
        x: &[f64],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
        lm: &[f64],
        gx: &mut [f64],
        gmu: &mut [f64],
        glam: &mut [f64],
    ) -> FemResult<f64> {
        let Geos::Quadratic(geo) = self.geometries(x)? else {
            unreachable!("a quadratic problem has quadratic geometries")
        };
        let st = self
            .states10(q, &geo, u, mu, lam)
            .ok_or_else(|| FemError::numerical("an element is inverted"))?;
        let parts: Vec<([[f64; 3]; 10], f64, f64)> = (0..self.tets.len())
            .into_par_iter()
            .map(|e| {
                let mut g = [[0.0; 3]; 10];
                let le = Self::elem_u10(q, lm, e);
                let (mut a, mut b) = (0.0, 0.0);
                for k in 0..NQ {
                    let (da, db) = kernel::vjp(&geo[e][k], &st[e][k], &le, &mut g);
                    a += da;
                    b += db;
                }
                (g, a, b)
            })
            .collect();
        for (e, (g, a, b)) in parts.iter().enumerate() {
            for k in 0..10 {
                for i in 0..3 {
                    gx[3 * q.topo.tets[e][k] + i] += g[k][i];
                }
            }
            gmu[self.material[e]] += a;
            glam[self.material[e]] += b;
        }
        let mut gp = 0.0;
        for f in 0..q.faces.len() {
            let s = self.faces[f].1;
            let nodes = q.faces[f];
            let (val, g) = p2::face_vjp(
                &Self::face_x6(q, x, u, f),
                &nodes.map(|n| node_of(lm, n)),
                &q.frule,
            );
            gp += s * val;
            for (b, &n) in nodes.iter().enumerate() {
                for i in 0..3 {
                    gx[3 * n + i] += s * p * g[b][i];
                }
            }
        }
        Ok(gp)
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn residual_jvp_p2(
        &self,
        q: &Quadratic,
        x: &[f64],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
        dx: Option<&[f64]>,
        dmu: Option<&[f64]>,
        dlam: Option<&[f64]>,
        dp: f64,
    ) -> FemResult<Vec<f64>> {
        let Geos::Quadratic(geo) = self.geometries(x)? else {
            unreachable!("a quadratic problem has quadratic geometries")
        };
        let st = self
            .states10(q, &geo, u, mu, lam)
            .ok_or_else(|| FemError::numerical("an element is inverted"))?;
        let zero = vec![0.0; 3 * self.n_nodes];
        let dxv = dx.unwrap_or(&zero);
        let parts: Vec<[[f64; 3]; 10]> = (0..self.tets.len())
            .into_par_iter()
            .map(|e| {
                let m = self.material[e];
                let de = Self::elem_u10(q, dxv, e);
                let mut dr = [[0.0; 3]; 10];
                for k in 0..NQ {
                    kernel::jvp(
                        &geo[e][k],
                        &st[e][k],
                        &de,
                        dmu.map_or(0.0, |d| d[m]),
                        dlam.map_or(0.0, |d| d[m]),
                        &mut dr,
                    );
                }
                dr
            })
            .collect();
        let mut r = vec![0.0; 3 * self.n_nodes];
        for (e, dr) in parts.iter().enumerate() {
            for k in 0..10 {
                for i in 0..3 {
                    r[3 * q.topo.tets[e][k] + i] += dr[k][i];
                }
            }
        }
        for f in 0..q.faces.len() {
            let s = self.faces[f].1;
            let nodes = q.faces[f];
            let xf = Self::face_x6(q, x, u, f);
            let load = p2::face_load(&xf, &q.frule);
            let dl = p2::face_jvp(&xf, &nodes.map(|n| node_of(dxv, n)), &q.frule);
            for (a, &n) in nodes.iter().enumerate() {
                for i in 0..3 {
                    r[3 * n + i] += s * (dp * load[a][i] + p * dl[a][i]);
                }
            }
        }
        Ok(r)
    }
}
