//! Assembly: element states, the residual (internal forces minus follower pressure) and the tangent, their factorization.

use super::*;

impl Problem {
    /// Displacements (or any nodal field) of the ten nodes of quadratic element `e`.
    pub(super) fn elem_u10(q: &Quadratic, u: &[f64], e: usize) -> [[f64; 3]; 10] {
        q.topo.tets[e].map(|n| node_of(u, n))
    }

    /// Integration-point states of the quadratic elements; `None` if one is inverted
    /// (`J <= 0` at any integration point).
    pub(super) fn states10(
        &self,
        q: &Quadratic,
        geo: &[Geo10],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
    ) -> Option<Vec<[kernel::State; NQ]>> {
        (0..self.tets.len())
            .into_par_iter()
            .map(|e| {
                let m = self.material[e];
                let ue = Self::elem_u10(q, u, e);
                let first = kernel::state(&geo[e][0], &ue, mu[m], lam[m])?;
                let mut out = [first; NQ];
                for k in 1..NQ {
                    out[k] = kernel::state(&geo[e][k], &ue, mu[m], lam[m])?;
                }
                Some(out)
            })
            .collect()
    }

    /// Positions `X + u` of the six nodes of quadratic pressure face `f`.
    pub(super) fn face_x6(q: &Quadratic, x: &[f64], u: &[f64], f: usize) -> [[f64; 3]; 6] {
        q.faces[f].map(|n| {
            let a = node_of(x, n);
            let b = node_of(u, n);
            [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
        })
    }

    pub(super) fn elem_u(&self, u: &[f64], e: usize) -> [[f64; 3]; 4] {
        self.tets[e].map(|n| node_of(u, n))
    }

    pub(super) fn face_x(&self, x: &[f64], u: &[f64], f: usize) -> [[f64; 3]; 3] {
        self.faces[f].0.map(|n| {
            let a = node_of(x, n);
            let b = node_of(u, n);
            [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
        })
    }

    /// Element states; `None` if an element is inverted.
    pub(super) fn states(
        &self,
        geo: &[Geo],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
    ) -> Option<Vec<kernel::State>> {
        (0..self.tets.len())
            .into_par_iter()
            .map(|e| {
                let m = self.material[e];
                kernel::state(&geo[e], &self.elem_u(u, e), mu[m], lam[m])
            })
            .collect()
    }

    /// Residual on all degrees of freedom and the two scales (internal force norm,
    /// external force norm: pressure and body forces); `None` if an element is inverted.
    /// Body forces at their full value (load factor 1).
    pub fn residual(
        &self,
        x: &[f64],
        geo: &Geos,
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
    ) -> Option<(Vec<f64>, f64, f64)> {
        self.residual_at(x, geo, u, mu, lam, p, 1.0)
    }

    /// [`Problem::residual`] with the body forces at load factor `t`.
    #[allow(clippy::too_many_arguments)]
    pub fn residual_at(
        &self,
        x: &[f64],
        geo: &Geos,
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
        t: f64,
    ) -> Option<(Vec<f64>, f64, f64)> {
        let mut r = vec![0.0; 3 * self.n_nodes];
        let mut fp = vec![0.0; 3 * self.n_nodes];
        let fi;
        match (geo, &self.quad) {
            (Geos::Linear(geo), None) => {
                let st = self.states(geo, u, mu, lam)?;
                let re: Vec<[[f64; 3]; 4]> = (0..self.tets.len())
                    .into_par_iter()
                    .map(|e| kernel::residual(&geo[e], &st[e]))
                    .collect();
                for (e, t) in self.tets.iter().enumerate() {
                    for a in 0..4 {
                        for i in 0..3 {
                            r[3 * t[a] + i] += re[e][a][i];
                        }
                    }
                }
                fi = norm(&r);
                for f in 0..self.faces.len() {
                    let (tri, s) = self.faces[f];
                    let a = kernel::area_vector(&self.face_x(x, u, f));
                    for &n in &tri {
                        for i in 0..3 {
                            fp[3 * n + i] += s * p * a[i] / 3.0;
                        }
                    }
                }
            }
            (Geos::Quadratic(geo), Some(q)) => {
                let st = self.states10(q, geo, u, mu, lam)?;
                let re: Vec<[[f64; 3]; 10]> = (0..self.tets.len())
                    .into_par_iter()
                    .map(|e| {
                        let mut acc = [[0.0; 3]; 10];
                        for k in 0..NQ {
                            let rk = kernel::residual(&geo[e][k], &st[e][k]);
                            for a in 0..10 {
                                for i in 0..3 {
                                    acc[a][i] += rk[a][i];
                                }
                            }
                        }
                        acc
                    })
                    .collect();
                for (e, t) in q.topo.tets.iter().enumerate() {
                    for a in 0..10 {
                        for i in 0..3 {
                            r[3 * t[a] + i] += re[e][a][i];
                        }
                    }
                }
                fi = norm(&r);
                for f in 0..q.faces.len() {
                    let s = self.faces[f].1;
                    let load = p2::face_load(&Self::face_x6(q, x, u, f), &q.frule);
                    for (a, &n) in q.faces[f].iter().enumerate() {
                        for i in 0..3 {
                            fp[3 * n + i] += s * p * load[a][i];
                        }
                    }
                }
            }
            _ => return None,
        }
        self.add_body_loads(geo, t, &mut fp);
        self.add_traction_loads(x, t, &mut fp);
        for (ri, fi) in r.iter_mut().zip(&fp) {
            *ri += fi;
        }
        Some((r, fi, norm(&fp)))
    }

    /// Assembles the free-free tangent values (CSC order); `None` if an element is
    /// inverted.
    pub fn tangent(
        &self,
        x: &[f64],
        geo: &Geos,
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
    ) -> Option<Vec<f64>> {
        let n_e = self.tets.len();
        let mats = match (geo, &self.quad) {
            (Geos::Linear(geo), None) => {
                let st = self.states(geo, u, mu, lam)?;
                let mut mats = vec![0.0; 144 * n_e + 81 * self.faces.len()];
                let (em, fm) = mats.split_at_mut(144 * n_e);
                em.par_chunks_mut(144).enumerate().for_each(|(e, k)| {
                    let k: &mut [f64; 144] = k.try_into().expect("144");
                    kernel::tangent(&geo[e], &st[e], k);
                });
                fm.par_chunks_mut(81).enumerate().for_each(|(f, k)| {
                    let k: &mut [f64; 81] = k.try_into().expect("81");
                    kernel::face_tangent(&self.face_x(x, u, f), self.faces[f].1 * p / 3.0, k);
                });
                mats
            }
            (Geos::Quadratic(geo), Some(q)) => {
                let st = self.states10(q, geo, u, mu, lam)?;
                let mut mats = vec![0.0; 900 * n_e + 324 * q.faces.len()];
                let (em, fm) = mats.split_at_mut(900 * n_e);
                em.par_chunks_mut(900).enumerate().for_each(|(e, k)| {
                    for j in 0..NQ {
                        kernel::tangent_add(&geo[e][j], &st[e][j], k);
                    }
                });
                fm.par_chunks_mut(324).enumerate().for_each(|(f, k)| {
                    let xf = Self::face_x6(q, x, u, f);
                    p2::face_tangent(&xf, self.faces[f].1 * p, &q.frule, k);
                });
                mats
            }
            _ => return None,
        };
        let mut vals = vec![0.0; self.row_idx.len()];
        vals.par_iter_mut().enumerate().for_each(|(k, v)| {
            let mut s = 0.0;
            for &i in &self.src[self.src_ptr[k]..self.src_ptr[k + 1]] {
                s += mats[i as usize];
            }
            *v = s;
        });
        Some(vals)
    }

    pub(super) fn symbolic(&self) -> SymbolicSparseColMat<usize> {
        SymbolicSparseColMat::new_checked(
            self.n_free,
            self.n_free,
            self.col_ptr.clone(),
            None,
            self.row_idx.clone(),
        )
    }

    /// Factorizes a tangent: Cholesky when `symmetric` and positive definite, else LU.
    pub fn factor(&self, vals: Vec<f64>, symmetric: bool) -> FemResult<Factor> {
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(FemError::numerical("the tangent holds non-finite values"));
        }
        let mat = SparseColMat::new(self.symbolic(), vals);
        if symmetric {
            let sym = self.symbolic_llt.get_or_init(|| {
                SymbolicLlt::try_new(mat.symbolic(), Side::Lower)
                    .map_err(|e| FemError::numerical(format!("{e:?}")))
            });
            if let Ok(sym) = sym
                && let Ok(f) = Llt::try_new_with_symbolic(sym.clone(), mat.as_ref(), Side::Lower)
            {
                return Ok(Factor::Llt(f));
            }
        }
        let sym = self
            .symbolic_lu
            .get_or_init(|| {
                SymbolicLu::try_new(mat.symbolic())
                    .map_err(|e| FemError::numerical(format!("{e:?}")))
            })
            .as_ref()
            .map_err(|e| e.clone().context("symbolic LU failed"))?;
        Lu::try_new_with_symbolic(sym.clone(), mat.as_ref())
            .map(|f| Factor::Lu(Box::new(f)))
            .map_err(|e| FemError::numerical(format!("the tangent is singular ({e:?})")))
    }

    /// Whether the tangent is symmetric at pressure `p` (no follower load).
    pub(super) fn symmetric(&self, p: f64) -> bool {
        self.faces.is_empty() || p == 0.0
    }
}
