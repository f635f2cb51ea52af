//! Problem setup: the element kind, free DOFs, the sparsity pattern, geometries of the reference mesh.

use super::*;

impl Problem {
    /// A problem on linear tetrahedra: `material[e] < n_materials` for every
    /// tetrahedron; pressure faces must be faces of tetrahedra (they are oriented here,
    /// out of the solid); supports on valid nodes. Errors are messages for the caller to
    /// wrap.
    pub fn new(
        mesh: &Mesh,
        material: Vec<usize>,
        n_materials: usize,
        faces: Vec<([usize; 3], f64)>,
        supports: Vec<Support>,
        end_faces: (Vec<usize>, Vec<usize>),
        settings: NewtonSettings,
    ) -> FemResult<Problem> {
        Problem::with_element(
            mesh,
            None,
            material,
            n_materials,
            faces,
            supports,
            end_faces,
            settings,
        )
    }

    /// A problem on linear tetrahedra (`quad = None`) or on the quadratic tetrahedra of
    /// `quad` (built from `mesh.tets`); then node indices (supports, and the vectors of
    /// all methods) run over the corners and mid-edge nodes, while `faces` and
    /// `end_faces` name corner nodes. As [`Problem::new`] otherwise.
    #[allow(clippy::too_many_arguments)]
    pub fn with_element(
        mesh: &Mesh,
        quad: Option<Topology>,
        material: Vec<usize>,
        n_materials: usize,
        faces: Vec<([usize; 3], f64)>,
        supports: Vec<Support>,
        end_faces: (Vec<usize>, Vec<usize>),
        settings: NewtonSettings,
    ) -> FemResult<Problem> {
        if let Some(t) = &quad
            && (t.n_corner != mesh.nodes.len() || t.tets.len() != mesh.tets.len())
        {
            return Err(FemError::invalid(
                "the quadratic topology is not that of the mesh",
            ));
        }
        let n_nodes = quad.as_ref().map_or(mesh.nodes.len(), Topology::n_nodes);
        if material.len() != mesh.tets.len() || material.iter().any(|&m| m >= n_materials) {
            return Err(FemError::invalid(
                "every tetrahedron needs a material index below the material count",
            ));
        }
        // Orient the pressure faces by their tetrahedron.
        let mut by_key: HashMap<[usize; 3], [usize; 3]> = HashMap::new();
        if !faces.is_empty() {
            for (f, e) in mesh.boundary_faces() {
                let t = mesh.tets[e];
                let tri = [t[FACES[f][0]], t[FACES[f][1]], t[FACES[f][2]]];
                let mut key = tri;
                key.sort_unstable();
                by_key.insert(key, tri);
            }
        }
        let mut oriented = Vec::with_capacity(faces.len());
        for (tri, s) in faces {
            let mut key = tri;
            key.sort_unstable();
            match by_key.get(&key) {
                Some(t) => oriented.push((*t, s)),
                None => {
                    return Err(FemError::invalid(format!(
                        "pressure triangle {tri:?} is not a boundary face of the tetrahedra"
                    )));
                }
            }
        }
        let quad = match quad {
            None => None,
            Some(topo) => {
                let faces = oriented
                    .iter()
                    .map(|(t, _)| {
                        topo.triangle(t).ok_or_else(|| {
                            FemError::invalid(format!(
                                "pressure triangle {t:?} has no mid-edge nodes"
                            ))
                        })
                    })
                    .collect::<FemResult<Vec<_>>>()?;
                Some(Quadratic {
                    topo,
                    faces,
                    rule: p2::tet_rule(),
                    frule: p2::tri_rule(),
                })
            }
        };
        let mut free_of = vec![0usize; 3 * n_nodes];
        for s in &supports {
            if s.node >= n_nodes || s.dir > 2 || !s.value.is_finite() {
                return Err(FemError::invalid(format!("invalid support {s:?}")));
            }
            free_of[3 * s.node + s.dir] = usize::MAX;
        }
        let mut n_free = 0;
        for f in free_of.iter_mut() {
            if *f != usize::MAX {
                *f = n_free;
                n_free += 1;
            }
        }
        if n_free == 0 {
            return Err(FemError::invalid("every degree of freedom is prescribed"));
        }
        let mut p = Problem {
            n_nodes,
            tets: mesh.tets.clone(),
            quad,
            material,
            n_materials,
            faces: oriented,
            supports,
            body: Vec::new(),
            tractions: Vec::new(),
            end_faces,
            settings,
            free_of,
            n_free,
            col_ptr: Vec::new(),
            row_idx: Vec::new(),
            src_ptr: Vec::new(),
            src: Vec::new(),
            symbolic_lu: std::sync::OnceLock::new(),
            symbolic_llt: std::sync::OnceLock::new(),
        };
        p.build_pattern()?;
        Ok(p)
    }

    /// Number of free degrees of freedom.
    pub fn n_free(&self) -> usize {
        self.n_free
    }

    /// Nonzeros of the free-free tangent.
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    pub(super) fn build_pattern(&mut self) -> FemResult<()> {
        let n = self.n_nodes;
        // Connectivity of the cells and pressure faces, with their matrix sizes.
        let (cells, faces): (Vec<&[usize]>, Vec<&[usize]>) = match &self.quad {
            None => (
                self.tets.iter().map(|t| &t[..]).collect(),
                self.faces.iter().map(|f| &f.0[..]).collect(),
            ),
            Some(q) => (
                q.topo.tets.iter().map(|t| &t[..]).collect(),
                q.faces.iter().map(|f| &f[..]).collect(),
            ),
        };
        let (esize, fsize) = (
            cells.first().map_or(0, |c| 9 * c.len() * c.len()),
            faces.first().map_or(0, |c| 9 * c.len() * c.len()),
        );
        let mut adj: Vec<Vec<usize>> = vec![Vec::new(); n];
        for t in &cells {
            for &a in *t {
                for &b in *t {
                    adj[a].push(b);
                }
            }
        }
        adj.par_iter_mut().for_each(|v| {
            v.sort_unstable();
            v.dedup();
        });
        // Columns of free dofs in order.
        let mut col_ptr = vec![0usize];
        let mut row_idx = Vec::new();
        for node in 0..n {
            for d in 0..3 {
                if self.free_of[3 * node + d] == usize::MAX {
                    continue;
                }
                for &m in &adj[node] {
                    for e in 0..3 {
                        let r = self.free_of[3 * m + e];
                        if r != usize::MAX {
                            row_idx.push(r);
                        }
                    }
                }
                col_ptr.push(row_idx.len());
            }
        }
        if row_idx.len() >= u32::MAX as usize {
            return Err(FemError::invalid("the mesh is too large"));
        }
        // Value slot of each (element or face, local row, local col).
        let n_e = cells.len();
        let total = esize * n_e + fsize * faces.len();
        if total >= u32::MAX as usize {
            return Err(FemError::invalid("the mesh is too large"));
        }
        let slot = |r: usize, c: usize| -> usize {
            let (lo, hi) = (col_ptr[c], col_ptr[c + 1]);
            lo + row_idx[lo..hi]
                .binary_search(&r)
                .expect("pattern holds element pairs")
        };
        let mut slots: Vec<(u32, u32)> = Vec::with_capacity(total);
        let mut push = |nodes: &[usize], base: usize, stride: usize| {
            for (a, &na) in nodes.iter().enumerate() {
                for i in 0..3 {
                    let r = self.free_of[3 * na + i];
                    if r == usize::MAX {
                        continue;
                    }
                    for (b, &nb) in nodes.iter().enumerate() {
                        for k in 0..3 {
                            let c = self.free_of[3 * nb + k];
                            if c == usize::MAX {
                                continue;
                            }
                            let local = (3 * a + i) * stride + 3 * b + k;
                            slots.push((slot(r, c) as u32, (base + local) as u32));
                        }
                    }
                }
            }
        };
        for (e, t) in cells.iter().enumerate() {
            push(t, esize * e, 3 * t.len());
        }
        for (f, tri) in faces.iter().enumerate() {
            push(tri, esize * n_e + fsize * f, 3 * tri.len());
        }
        slots.par_sort_unstable();
        let nnz = row_idx.len();
        let mut src_ptr = vec![0usize; nnz + 1];
        for &(k, _) in &slots {
            src_ptr[k as usize + 1] += 1;
        }
        for k in 0..nnz {
            src_ptr[k + 1] += src_ptr[k];
        }
        self.src = slots.into_iter().map(|(_, s)| s).collect();
        self.src_ptr = src_ptr;
        self.col_ptr = col_ptr;
        self.row_idx = row_idx;
        Ok(())
    }

    /// The full displacement vector at load factor `t` from free values.
    pub(super) fn expand(&self, free: &[f64], t: f64) -> Vec<f64> {
        let mut u = vec![0.0; 3 * self.n_nodes];
        for (d, &f) in self.free_of.iter().enumerate() {
            if f != usize::MAX {
                u[d] = free[f];
            }
        }
        for s in &self.supports {
            u[3 * s.node + s.dir] = t * s.value;
        }
        u
    }

    pub(super) fn gather_free(&self, full: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.n_free];
        for (d, &f) in self.free_of.iter().enumerate() {
            if f != usize::MAX {
                out[f] = full[d];
            }
        }
        out
    }

    /// Element reference geometries; an error names the first bad tetrahedron.
    pub fn geometries(&self, x: &[f64]) -> FemResult<Geos> {
        match &self.quad {
            None => self.linear_geometries(x).map(Geos::Linear),
            Some(q) => q
                .topo
                .tets
                .par_iter()
                .enumerate()
                .map(|(e, t)| {
                    p2::geometry(&t.map(|n| node_of(x, n)), &q.rule).ok_or_else(|| {
                        FemError::invalid(format!(
                            "quadratic tetrahedron {e} has a non-positive Jacobian determinant at an integration point in the given node coordinates"
                        ))
                    })
                })
                .collect::<Result<Vec<_>, _>>()
                .map(Geos::Quadratic),
        }
    }

    pub(super) fn linear_geometries(&self, x: &[f64]) -> FemResult<Vec<Geo>> {
        self.tets
            .par_iter()
            .enumerate()
            .map(|(e, t)| {
                let p = t.map(|n| node_of(x, n));
                kernel::geometry(&p).ok_or_else(|| {
                    let v = super::super::mesh::signed_volume(&p, &[0, 1, 2, 3]) / 6.0;
                    let what = if v.is_finite() {
                        format!("is inverted or degenerate (volume {v:e})")
                    } else {
                        "has non-finite node coordinates".to_string()
                    };
                    FemError::invalid(format!(
                        "tetrahedron {e} (nodes {} {} {} {}) {what} in the given node coordinates X",
                        t[0], t[1], t[2], t[3]
                    ))
                })
            })
            .collect()
    }
}
