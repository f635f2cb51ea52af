//! The static nonlinear solid: a problem definition (mesh, material per cell, follower
//! pressure faces, Dirichlet supports), parallel sparse assembly of the residual and
//! tangent, Newton's method with a backtracking line search and adaptive load stepping,
//! sparse direct solves (faer: Cholesky when the tangent is symmetric positive definite,
//! LU otherwise), and the pieces of the implicit-function-theorem adjoint.
//!
//! Residual on the free degrees of freedom, at load factor `t`:
//! `R(u) = sum_e r_e(u) + sum_faces (s p_t / 3) a_f(X + u) = 0`, where `s = ±1` is the
//! face's chamber sign, `p_t = t p` and prescribed displacements are `t u_D`.
//!
//! Newton: `K du = -R`, `u <- u + alpha du` with `alpha` halved until no element inverts
//! and either `|R(u + alpha du)| <= (1 - 1e-4 alpha) |R(u)|` or
//! `|du · R(u + alpha du)| <= |du · R(u)| / 2` (the projected residual, Bonet & Wood's
//! line-search criterion). Converged when `|R|_2 <= rtol * max(|f_int|_2, |f_pressure|_2)`
//! over all degrees of freedom, or when the Newton step is below `1e-13 |u|_inf` (the
//! residual has reached its round-off floor). A load
//! step that does not converge within `max_iter` iterations is halved (at most `max_cuts`
//! times in a row); a step that converges in at most 4 iterations doubles the next one.
//! The total number of Newton iterations is bounded by `max_total`, so a solve always
//! ends; a failure reports its residual history.

use super::kernel::{self, Geo};
use super::mesh::{FACES, Mesh};
use super::p2::{self, Geo10, NQ, NQF, TetPoint, Topology, TriPoint};
use faer::linalg::solvers::SolveCore;
use faer::sparse::linalg::solvers::{Llt, Lu, SymbolicLlt, SymbolicLu};
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use faer::{Conj, MatMut, Side};
use rayon::prelude::*;
use std::collections::HashMap;
use std::fmt;

/// Newton and load-stepping settings.
#[derive(Clone, Debug, PartialEq)]
pub struct NewtonSettings {
    /// Initial number of load steps (the step size adapts).
    pub steps: usize,
    /// Newton iterations per load step before the step is cut.
    pub max_iter: usize,
    /// Relative residual tolerance.
    pub rtol: f64,
    /// Consecutive step cuts allowed.
    pub max_cuts: usize,
    /// Bound on the total number of Newton iterations of one solve.
    pub max_total: usize,
}

impl Default for NewtonSettings {
    fn default() -> Self {
        NewtonSettings {
            steps: 1,
            max_iter: 20,
            rtol: 1e-10,
            max_cuts: 10,
            max_total: 400,
        }
    }
}

/// One Newton iteration of the history: load factor, iteration in its step, residual
/// norm before the update, and the line-search step length taken.
#[derive(Clone, Debug, PartialEq)]
pub struct HistoryEntry {
    /// Load factor of the step.
    pub load: f64,
    /// Iteration within the step.
    pub iter: usize,
    /// `|R|_2`.
    pub residual: f64,
    /// Line-search step length (0 if no step was taken).
    pub alpha: f64,
}

/// Why a solve failed, with its residual history.
#[derive(Clone, Debug, PartialEq)]
pub struct SolveFailure {
    /// What went wrong.
    pub message: String,
    /// Every Newton iteration taken.
    pub history: Vec<HistoryEntry>,
}

impl fmt::Display for SolveFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}; residual history (load factor, iteration, |R|):",
            self.message
        )?;
        let n = self.history.len();
        let skip = n.saturating_sub(30);
        if skip > 0 {
            write!(f, " ({skip} earlier iterations omitted)")?;
        }
        for h in &self.history[skip..] {
            write!(f, " ({:.4}, {}, {:.3e})", h.load, h.iter, h.residual)?;
        }
        Ok(())
    }
}

/// A prescribed displacement component.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Support {
    /// Node.
    pub node: usize,
    /// Component (0, 1, 2).
    pub dir: usize,
    /// Value at full load (scaled by the load factor).
    pub value: f64,
}

/// The quadratic (P2) discretization of a [`Problem`]: its topology, the 6-node pressure
/// triangles (parallel to [`Problem::faces`]) and the quadrature rules.
#[derive(Debug)]
pub struct Quadratic {
    /// Edges, mid nodes and 10-node tetrahedra.
    pub topo: Topology,
    /// The 6-node triangle of each pressure face.
    pub faces: Vec<[usize; 6]>,
    rule: [TetPoint; NQ],
    frule: [TriPoint; NQF],
}

/// Integration-point geometries of all elements, from [`Problem::geometries`]; only the
/// problem that made them can use them.
#[derive(Clone, Debug)]
pub enum Geos {
    /// Linear tetrahedra: one geometry each.
    Linear(Vec<Geo>),
    /// Quadratic tetrahedra: one geometry per integration point.
    Quadratic(Vec<Geo10>),
}

/// A solid problem on a fixed mesh topology. Node coordinates, material parameters and
/// the pressure are arguments of its methods, so that the same problem serves the
/// solve, its derivatives and finite-difference checks.
#[derive(Debug)]
pub struct Problem {
    /// Number of nodes (with the mid-edge nodes of a quadratic problem).
    pub n_nodes: usize,
    /// Tetrahedra (their corner nodes).
    pub tets: Vec<[usize; 4]>,
    /// The quadratic discretization, or `None` for linear tetrahedra.
    pub quad: Option<Quadratic>,
    /// Material index of each tetrahedron.
    pub material: Vec<usize>,
    /// Number of materials.
    pub n_materials: usize,
    /// Pressure faces: corner nodes (right-hand normal out of the solid) and chamber sign.
    pub faces: Vec<([usize; 3], f64)>,
    /// Prescribed displacement components.
    pub supports: Vec<Support>,
    /// Nodes of the back (min x) and front (max x) end faces, for the bending angle.
    pub end_faces: (Vec<usize>, Vec<usize>),
    /// Solver settings.
    pub settings: NewtonSettings,
    /// Free index of each degree of freedom (`usize::MAX` if prescribed).
    free_of: Vec<usize>,
    /// Free degrees of freedom.
    n_free: usize,
    /// CSC pattern of the free-free tangent.
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// Gather lists: for value slot `k`, sources `src[src_ptr[k]..src_ptr[k+1]]` index
    /// the concatenated element (144 each) and face (81 each) matrices.
    src_ptr: Vec<usize>,
    src: Vec<u32>,
    /// Whether the lower triangle of each column is stored first (always true here).
    symbolic_lu: std::sync::OnceLock<Result<SymbolicLu<usize>, String>>,
    symbolic_llt: std::sync::OnceLock<Result<SymbolicLlt<usize>, String>>,
}

/// A factorized tangent.
pub enum Factor {
    /// Cholesky (symmetric positive definite tangent).
    Llt(Llt<usize, f64>),
    /// LU with partial pivoting.
    Lu(Box<Lu<usize, f64>>),
}

impl fmt::Debug for Factor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Factor::Llt(_) => "Factor::Llt",
            Factor::Lu(_) => "Factor::Lu",
        })
    }
}

impl Factor {
    /// Solves `K x = b` (or `K^T x = b`) in place.
    pub fn solve(&self, b: &mut [f64], transpose: bool) {
        let n = b.len();
        let m = MatMut::from_column_major_slice_mut(b, n, 1);
        match (self, transpose) {
            (Factor::Llt(f), false) => f.solve_in_place_with_conj(Conj::No, m),
            (Factor::Llt(f), true) => f.solve_transpose_in_place_with_conj(Conj::No, m),
            (Factor::Lu(f), false) => f.solve_in_place_with_conj(Conj::No, m),
            (Factor::Lu(f), true) => f.solve_transpose_in_place_with_conj(Conj::No, m),
        }
    }

    /// "Cholesky" or "LU".
    pub fn kind(&self) -> &'static str {
        match self {
            Factor::Llt(_) => "Cholesky",
            Factor::Lu(_) => "LU",
        }
    }
}

/// A converged state.
#[derive(Debug)]
pub struct Solution {
    /// Displacements (all degrees of freedom, node-major).
    pub u: Vec<f64>,
    /// Newton history of the whole solve.
    pub history: Vec<HistoryEntry>,
    /// Number of load steps taken.
    pub steps: usize,
}

/// Timing and counts of a solve, for benchmarks.
#[derive(Clone, Debug, Default)]
pub struct Stats {
    /// Tangent assemblies.
    pub assemblies: usize,
    /// Seconds in tangent assembly (element matrices and gather).
    pub assembly_time: f64,
    /// Numeric factorizations.
    pub factorizations: usize,
    /// Seconds in factorizations and solves.
    pub factor_time: f64,
}

fn node_of(x: &[f64], n: usize) -> [f64; 3] {
    [x[3 * n], x[3 * n + 1], x[3 * n + 2]]
}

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
    ) -> Result<Problem, String> {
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
    ) -> Result<Problem, String> {
        if let Some(t) = &quad
            && (t.n_corner != mesh.nodes.len() || t.tets.len() != mesh.tets.len())
        {
            return Err("the quadratic topology is not that of the mesh".into());
        }
        let n_nodes = quad.as_ref().map_or(mesh.nodes.len(), Topology::n_nodes);
        if material.len() != mesh.tets.len() || material.iter().any(|&m| m >= n_materials) {
            return Err("every tetrahedron needs a material index below the material count".into());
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
                    return Err(format!(
                        "pressure triangle {tri:?} is not a boundary face of the tetrahedra"
                    ));
                }
            }
        }
        let quad = match quad {
            None => None,
            Some(topo) => {
                let faces = oriented
                    .iter()
                    .map(|(t, _)| {
                        topo.triangle(t)
                            .ok_or_else(|| format!("pressure triangle {t:?} has no mid-edge nodes"))
                    })
                    .collect::<Result<Vec<_>, String>>()?;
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
                return Err(format!("invalid support {s:?}"));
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
            return Err("every degree of freedom is prescribed".into());
        }
        let mut p = Problem {
            n_nodes,
            tets: mesh.tets.clone(),
            quad,
            material,
            n_materials,
            faces: oriented,
            supports,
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

    fn build_pattern(&mut self) -> Result<(), String> {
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
            return Err("the mesh is too large".into());
        }
        // Value slot of each (element or face, local row, local col).
        let n_e = cells.len();
        let total = esize * n_e + fsize * faces.len();
        if total >= u32::MAX as usize {
            return Err("the mesh is too large".into());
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
    fn expand(&self, free: &[f64], t: f64) -> Vec<f64> {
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

    fn gather_free(&self, full: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.n_free];
        for (d, &f) in self.free_of.iter().enumerate() {
            if f != usize::MAX {
                out[f] = full[d];
            }
        }
        out
    }

    /// Element reference geometries; an error names the first bad tetrahedron.
    pub fn geometries(&self, x: &[f64]) -> Result<Geos, String> {
        match &self.quad {
            None => self.linear_geometries(x).map(Geos::Linear),
            Some(q) => q
                .topo
                .tets
                .par_iter()
                .enumerate()
                .map(|(e, t)| {
                    p2::geometry(&t.map(|n| node_of(x, n)), &q.rule).ok_or_else(|| {
                        format!(
                            "quadratic tetrahedron {e} has a non-positive Jacobian determinant at an integration point in the given node coordinates"
                        )
                    })
                })
                .collect::<Result<Vec<_>, _>>()
                .map(Geos::Quadratic),
        }
    }

    fn linear_geometries(&self, x: &[f64]) -> Result<Vec<Geo>, String> {
        self.tets
            .par_iter()
            .enumerate()
            .map(|(e, t)| {
                kernel::geometry(&t.map(|n| node_of(x, n))).ok_or_else(|| {
                    format!("tetrahedron {e} has non-positive volume in the given node coordinates")
                })
            })
            .collect()
    }

    /// Displacements (or any nodal field) of the ten nodes of quadratic element `e`.
    fn elem_u10(q: &Quadratic, u: &[f64], e: usize) -> [[f64; 3]; 10] {
        q.topo.tets[e].map(|n| node_of(u, n))
    }

    /// Integration-point states of the quadratic elements; `None` if one is inverted
    /// (`J <= 0` at any integration point).
    fn states10(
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
    fn face_x6(q: &Quadratic, x: &[f64], u: &[f64], f: usize) -> [[f64; 3]; 6] {
        q.faces[f].map(|n| {
            let a = node_of(x, n);
            let b = node_of(u, n);
            [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
        })
    }

    fn elem_u(&self, u: &[f64], e: usize) -> [[f64; 3]; 4] {
        self.tets[e].map(|n| node_of(u, n))
    }

    fn face_x(&self, x: &[f64], u: &[f64], f: usize) -> [[f64; 3]; 3] {
        self.faces[f].0.map(|n| {
            let a = node_of(x, n);
            let b = node_of(u, n);
            [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
        })
    }

    /// Element states; `None` if an element is inverted.
    fn states(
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
    /// pressure force norm); `None` if an element is inverted.
    pub fn residual(
        &self,
        x: &[f64],
        geo: &Geos,
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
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

    fn symbolic(&self) -> SymbolicSparseColMat<usize> {
        SymbolicSparseColMat::new_checked(
            self.n_free,
            self.n_free,
            self.col_ptr.clone(),
            None,
            self.row_idx.clone(),
        )
    }

    /// Factorizes a tangent: Cholesky when `symmetric` and positive definite, else LU.
    pub fn factor(&self, vals: Vec<f64>, symmetric: bool) -> Result<Factor, String> {
        if vals.iter().any(|v| !v.is_finite()) {
            return Err("the tangent holds non-finite values".into());
        }
        let mat = SparseColMat::new(self.symbolic(), vals);
        if symmetric {
            let sym = self.symbolic_llt.get_or_init(|| {
                SymbolicLlt::try_new(mat.symbolic(), Side::Lower).map_err(|e| format!("{e:?}"))
            });
            if let Ok(sym) = sym
                && let Ok(f) = Llt::try_new_with_symbolic(sym.clone(), mat.as_ref(), Side::Lower)
            {
                return Ok(Factor::Llt(f));
            }
        }
        let sym = self
            .symbolic_lu
            .get_or_init(|| SymbolicLu::try_new(mat.symbolic()).map_err(|e| format!("{e:?}")))
            .as_ref()
            .map_err(|e| format!("symbolic LU failed: {e}"))?;
        Lu::try_new_with_symbolic(sym.clone(), mat.as_ref())
            .map(|f| Factor::Lu(Box::new(f)))
            .map_err(|e| format!("the tangent is singular ({e:?})"))
    }

    /// Whether the tangent is symmetric at pressure `p` (no follower load).
    fn symmetric(&self, p: f64) -> bool {
        self.faces.is_empty() || p == 0.0
    }

    /// Solves for the displacements at pressure `p` (and the supports' full values),
    /// starting from `start` (a converged state at pressure `start_p` and load factor
    /// `start_t` of the prescribed values), by adaptive load stepping.
    pub fn solve(
        &self,
        x: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
        start: Option<(&[f64], f64, f64)>,
        stats: &mut Stats,
    ) -> Result<Solution, SolveFailure> {
        let fail = |m: String, h: &[HistoryEntry]| SolveFailure {
            message: m,
            history: h.to_vec(),
        };
        let geo = self.geometries(x).map_err(|m| fail(m, &[]))?;
        let (mut u, p0, t0) = match start {
            Some((u, p0, t0)) => (u.to_vec(), p0, t0),
            None => (vec![0.0; 3 * self.n_nodes], 0.0, 0.0),
        };
        let s = &self.settings;
        let mut history = Vec::new();
        let mut done = 0.0f64;
        let mut dt = 1.0 / s.steps.max(1) as f64;
        let mut cuts = 0;
        let mut steps = 0;
        let mut last_ok = u.clone();
        while done < 1.0 {
            let target = (done + dt).min(1.0);
            let pt = p0 + target * (p - p0);
            let tt = t0 + target * (1.0 - t0);
            let mut free = self.gather_free(&u);
            let outcome = self.newton(
                x,
                &geo,
                mu,
                lam,
                pt,
                tt,
                &mut free,
                target,
                &mut history,
                stats,
            );
            if history.len() > s.max_total {
                return Err(fail(
                    format!("more than {} Newton iterations in total", s.max_total),
                    &history,
                ));
            }
            match outcome {
                Ok(iters) => {
                    u = self.expand(&free, tt);
                    last_ok.clone_from(&u);
                    done = target;
                    steps += 1;
                    cuts = 0;
                    if iters <= 4 {
                        dt *= 2.0;
                    }
                }
                Err(why) => {
                    cuts += 1;
                    if cuts > s.max_cuts {
                        return Err(fail(
                            format!(
                                "Newton did not converge at pressure {pt:.6e} (load factor {target:.6}) after {} step cuts: {why}",
                                s.max_cuts
                            ),
                            &history,
                        ));
                    }
                    u.clone_from(&last_ok);
                    dt *= 0.5;
                }
            }
        }
        Ok(Solution { u, history, steps })
    }

    /// Newton iterations at one load; `Ok(iterations)` when converged.
    fn newton(
        &self,
        x: &[f64],
        geo: &Geos,
        mu: &[f64],
        lam: &[f64],
        p: f64,
        t: f64,
        free: &mut [f64],
        load: f64,
        history: &mut Vec<HistoryEntry>,
        stats: &mut Stats,
    ) -> Result<usize, String> {
        let eval = |free: &[f64]| -> Option<(Vec<f64>, f64, f64, f64)> {
            let u = self.expand(free, t);
            let (r, fi, fp) = self.residual(x, geo, &u, mu, lam, p)?;
            let rf = self.gather_free(&r);
            let n = norm(&rf);
            n.is_finite().then_some((rf, n, fi, fp))
        };
        let Some((mut r, mut rn, mut fi, mut fp)) = eval(free) else {
            return Err("an element inverts at the start of the step".into());
        };
        for it in 0..=self.settings.max_iter {
            let scale = fi.max(fp).max(1e-300);
            if rn <= self.settings.rtol * scale {
                history.push(HistoryEntry {
                    load,
                    iter: it,
                    residual: rn,
                    alpha: 0.0,
                });
                return Ok(it);
            }
            if it == self.settings.max_iter {
                break;
            }
            let u = self.expand(free, t);
            let t0 = std::time::Instant::now();
            let vals = self
                .tangent(x, geo, &u, mu, lam, p)
                .ok_or("an element is inverted")?;
            stats.assembly_time += t0.elapsed().as_secs_f64();
            stats.assemblies += 1;
            let t0 = std::time::Instant::now();
            let fac = self.factor(vals, self.symmetric(p))?;
            let mut du: Vec<f64> = r.iter().map(|v| -v).collect();
            fac.solve(&mut du, false);
            stats.factor_time += t0.elapsed().as_secs_f64();
            stats.factorizations += 1;
            if du.iter().any(|v| !v.is_finite()) {
                return Err("the Newton step is not finite (singular tangent)".into());
            }
            // A step below round-off of the displacements: converged.
            let du_max = du.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let u_max = free.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if du_max <= 1e-13 * u_max {
                history.push(HistoryEntry {
                    load,
                    iter: it,
                    residual: rn,
                    alpha: 0.0,
                });
                return Ok(it);
            }
            // Backtracking: accept a decrease of |R| or of the residual projected on the
            // step, |du . R(u + alpha du)| <= |du . R(u)| / 2 (Bonet & Wood's criterion,
            // which bending-dominated steps need: their membrane residual grows first).
            let s0 = dotv(&du, &r).abs();
            let mut alpha = 1.0;
            let mut accepted = None;
            for _ in 0..12 {
                let trial: Vec<f64> = free.iter().zip(&du).map(|(a, b)| a + alpha * b).collect();
                if let Some(e) = eval(&trial)
                    && (e.1 <= (1.0 - 1e-4 * alpha) * rn || dotv(&du, &e.0).abs() <= 0.5 * s0)
                {
                    accepted = Some((trial, e));
                    break;
                }
                alpha *= 0.5;
            }
            history.push(HistoryEntry {
                load,
                iter: it,
                residual: rn,
                alpha: if accepted.is_some() { alpha } else { 0.0 },
            });
            match accepted {
                Some((trial, e)) => {
                    free.copy_from_slice(&trial);
                    (r, rn, fi, fp) = e;
                }
                None => return Err(format!("the line search failed at |R| = {rn:.3e}")),
            }
        }
        Err(format!(
            "no convergence in {} iterations (|R| = {rn:.3e})",
            self.settings.max_iter
        ))
    }

    /// The converged tangent at `u`, factorized (for the adjoint).
    pub fn factor_at(
        &self,
        x: &[f64],
        u: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: f64,
    ) -> Result<Factor, String> {
        let geo = self.geometries(x)?;
        let vals = self
            .tangent(x, &geo, u, mu, lam, p)
            .ok_or("an element is inverted")?;
        self.factor(vals, self.symmetric(p))
    }

    /// `K v` for tangent values `vals` (CSC order) and a free vector `v`.
    pub fn matvec(&self, vals: &[f64], v: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.n_free];
        for c in 0..self.n_free {
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                out[self.row_idx[k]] += vals[k] * v[c];
            }
        }
        out
    }

    /// Free part of a full vector.
    pub fn restrict(&self, full: &[f64]) -> Vec<f64> {
        self.gather_free(full)
    }

    /// Full vector (zeros at prescribed dofs) from a free one.
    pub fn prolong(&self, free: &[f64]) -> Vec<f64> {
        let mut u = vec![0.0; 3 * self.n_nodes];
        for (d, &f) in self.free_of.iter().enumerate() {
            if f != usize::MAX {
                u[d] = free[f];
            }
        }
        u
    }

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
    ) -> Result<f64, String> {
        if let Some(q) = &self.quad {
            return self.residual_vjp_p2(q, x, u, mu, lam, p, lm, gx, gmu, glam);
        }
        let geo = self.linear_geometries(x)?;
        let st = self
            .states(&geo, u, mu, lam)
            .ok_or("an element is inverted")?;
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
            gp += s / 3.0 * super::mesh::dot(big, a);
            // d/dX_j of (s p / 3) Λ · a = (s p / 6) Λ × w_j
            for j in 0..3 {
                let c = super::mesh::cross(big, w[j]);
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
    ) -> Result<Vec<f64>, String> {
        if let Some(q) = &self.quad {
            return self.residual_jvp_p2(q, x, u, mu, lam, p, dx, dmu, dlam, dp);
        }
        let geo = self.linear_geometries(x)?;
        let st = self
            .states(&geo, u, mu, lam)
            .ok_or("an element is inverted")?;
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
                let c = super::mesh::cross(w[j], node_of(dxv, tri[j]));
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
        Ok(r)
    }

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
            let ua = super::mesh::dot(ub, a);
            wsum += -s * p * ua;
            dwdp += -s * ua;
            if let Some((gu, gx, w)) = grad.as_mut() {
                let wv = kernel::edge_w(&xf);
                for j in 0..3 {
                    let c = super::mesh::cross(ub, wv[j]);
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
    ) -> Result<Vec<([f64; 9], f64)>, String> {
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
                .ok_or("an element is inverted")?;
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
            .ok_or("an element is inverted")?;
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
}

/// The quadratic-element parts of the adjoint pieces and the work (see `p2.rs` for the
/// face equations; the integration-point kernels are those of the linear element).
impl Problem {
    #[allow(clippy::too_many_arguments)]
    fn residual_vjp_p2(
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
    ) -> Result<f64, String> {
        let Geos::Quadratic(geo) = self.geometries(x)? else {
            unreachable!("a quadratic problem has quadratic geometries")
        };
        let st = self
            .states10(q, &geo, u, mu, lam)
            .ok_or("an element is inverted")?;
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
    fn residual_jvp_p2(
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
    ) -> Result<Vec<f64>, String> {
        let Geos::Quadratic(geo) = self.geometries(x)? else {
            unreachable!("a quadratic problem has quadratic geometries")
        };
        let st = self
            .states10(q, &geo, u, mu, lam)
            .ok_or("an element is inverted")?;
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

    /// `W = -sum_faces s p ∫ u · n dξ dη` on the quadratic faces, as [`Problem::work`].
    fn work_p2(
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

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

pub(crate) fn dotv(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
