//! The `fem.*` operators: `fem.nodes` (mesh node coordinates), `fem.solve` (the static
//! nonlinear solve with its implicit-function-theorem adjoint) and `fem.csv` (a numeric
//! table, for calibration data).
//!
//! `fem.solve(X, mu, lambda, p)` solves `R(u; X, mu, lambda, p) = 0` and returns the record
//! `{displacement, angle, work}`. Its derivatives (the operator's own adjoint, since the
//! runtime has no implicit-solve construct yet): with `K = dR/du` at the converged state
//! (factorized once more there when derivatives are requested),
//!
//! - reverse: `K^T λ = ū + ᾱ dα/du + w̄ dW/du` (one transposed solve per pressure), then
//!   `X̄ = ᾱ dα/dX + w̄ dW/dX - λ^T dR/dX`, `mū = -λ^T dR/dmu`, `λ̄ame = -λ^T dR/dlambda`,
//!   `p̄ = w̄ dW/dp - λ^T dR/dp`;
//! - forward: `K u̇ = -(dR/dX Ẋ + dR/dmu mu̇ + dR/dlambda λ̇ + dR/dp ṗ)`, then
//!   `α̇ = dα/du u̇ + dα/dX Ẋ`, `Ẇ = dW/du u̇ + dW/dX Ẋ + dW/dp ṗ`.
//!
//! With `element = "p2"` the problem runs on the quadratic tetrahedra of the mesh
//! ([`super::p2`]): the mid-edge nodes' coordinates are the means of `X`'s edge ends
//! (`X_full = T X`, [`super::p2::Topology::lift`]), so `X̄ = T^T X̄_full`, `Ẋ_full = T Ẋ`,
//! and the `displacement` output is that of the corner nodes.

use super::mesh::Mesh;
use super::p2::Topology;
use super::solid::{Factor, NewtonSettings, Problem, Stats, Support};
use super::vtk;
use eel_runtime::operator::{InputCotangents, OutputTangents, expect_arity};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, AttrUnit, Attrs, DerivArgs, OpError, OpInfo, Operator,
    Registry, Saved, Shape, Tensor, Uses,
};
use std::borrow::Cow;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// Where the mesh comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum MeshSource {
    /// A Gmsh file.
    File(String),
    /// A structured box: size and cell counts.
    Box([f64; 3], [usize; 3]),
}

/// Loads a mesh and scales its coordinates.
pub fn load_mesh(op: &str, src: &MeshSource, scale: f64) -> Result<Mesh, OpError> {
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(OpError::invalid(
            op,
            format!("length_scale must be positive, got {scale}"),
        ));
    }
    let mut m = match src {
        MeshSource::File(path) => Mesh::read_gmsh(Path::new(path))
            .map_err(|e| OpError::invalid(op, format!("mesh `{path}`: {e}")))?,
        MeshSource::Box(size, cells) => {
            Mesh::boxed(*size, *cells).map_err(|e| OpError::invalid(op, e.to_string()))?
        }
    };
    for p in m
        .nodes
        .iter_mut()
        .chain(m.edge_nodes.iter_mut().map(|(_, p)| p))
    {
        for v in p.iter_mut() {
            *v *= scale;
        }
    }
    Ok(m)
}

fn mesh_source(op: &str, a: &Attrs) -> Result<MeshSource, OpError> {
    let path = a.str(op, "mesh")?.to_string();
    let size = a.floats(op, "box")?;
    let cells = a.ints(op, "cells")?;
    match (path.is_empty(), size.is_empty()) {
        (false, true) => Ok(MeshSource::File(path)),
        (true, false) => {
            if size.len() != 3 || cells.len() != 3 || cells.iter().any(|&c| c < 1) {
                return Err(OpError::invalid(
                    op,
                    format!(
                        "a box mesh needs `box = [Lx, Ly, Lz]` and `cells = [nx, ny, nz]` (positive), got box {size:?} and cells {cells:?}"
                    ),
                ));
            }
            Ok(MeshSource::Box(
                [size[0], size[1], size[2]],
                [cells[0] as usize, cells[1] as usize, cells[2] as usize],
            ))
        }
        (true, true) => Err(OpError::invalid(
            op,
            "give a mesh: `mesh = \"file.msh\"` or `box = [Lx, Ly, Lz], cells = [nx, ny, nz]`",
        )),
        (false, false) => Err(OpError::invalid(
            op,
            "give either `mesh` or `box`, not both",
        )),
    }
}

fn mesh_attrs() -> Vec<AttrSpec> {
    vec![
        AttrSpec::optional("mesh", AttrKind::Path, Attr::Str(String::new())),
        AttrSpec::optional("box", AttrKind::Floats, Attr::Floats(vec![])),
        AttrSpec::optional("cells", AttrKind::Ints, Attr::Ints(vec![])),
        AttrSpec::optional("length_scale", AttrKind::Float, Attr::Float(1.0)),
    ]
}

/// `fem.nodes`: the node coordinates `[N, 3]` of a mesh (scaled), for `fem.solve`'s `X`.
#[derive(Debug)]
pub struct FemNodes {
    nodes: Vec<[f64; 3]>,
}

impl Operator for FemNodes {
    fn name(&self) -> &str {
        "fem.nodes"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("fem.nodes", inputs, 0)?;
        Ok(vec![Shape::new(&[self.nodes.len(), 3])])
    }

    fn forward(&self, _: &[&Tensor], out: &mut [Tensor], _: bool) -> Result<Saved, OpError> {
        for (o, v) in out[0]
            .data_mut()
            .iter_mut()
            .zip(self.nodes.iter().flatten())
        {
            *o = *v;
        }
        Ok(None)
    }

    fn uses(&self, _: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        _: &DerivArgs<'_>,
        _: &mut [Tensor],
        _: &[bool],
    ) -> Result<InputCotangents, OpError> {
        Ok(InputCotangents::new())
    }

    fn jvp(&self, args: &DerivArgs<'_>, _: &[Option<&Tensor>]) -> Result<OutputTangents, OpError> {
        Ok(std::iter::once(args.zeros(args.output_shape(0))).collect())
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

/// `fem.csv`: a CSV file of numbers as a `[rows, cols]` tensor (a first line that is not
/// numeric is a header and skipped; `#` starts a comment line).
#[derive(Debug)]
pub struct FemCsv {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl FemCsv {
    /// Reads `path`.
    pub fn read(path: &str) -> Result<FemCsv, OpError> {
        let op = "fem.csv";
        let text = crate::io::read_text(Path::new(path)).map_err(|e| OpError::invalid(op, e))?;
        let mut data = Vec::new();
        let mut cols = 0;
        let mut rows = 0;
        for (i, line) in text.lines().enumerate() {
            let l = line.trim();
            if l.is_empty() || l.starts_with('#') {
                continue;
            }
            let vals: Result<Vec<f64>, _> = l.split(',').map(|t| t.trim().parse::<f64>()).collect();
            match vals {
                Ok(v) => {
                    if rows == 0 {
                        cols = v.len();
                    } else if v.len() != cols {
                        return Err(OpError::invalid(
                            op,
                            format!(
                                "`{path}` line {}: expected {cols} values, found {}",
                                i + 1,
                                v.len()
                            ),
                        ));
                    }
                    if v.iter().any(|x| !x.is_finite()) {
                        return Err(OpError::invalid(
                            op,
                            format!("`{path}` line {}: non-finite value", i + 1),
                        ));
                    }
                    data.extend(v);
                    rows += 1;
                }
                Err(_) if rows == 0 && data.is_empty() && i == first_content(&text) => {}
                Err(_) => {
                    return Err(OpError::invalid(
                        op,
                        format!(
                            "`{path}` line {}: expected comma-separated numbers, found `{l}`",
                            i + 1
                        ),
                    ));
                }
            }
        }
        if rows == 0 {
            return Err(OpError::invalid(
                op,
                format!("`{path}` holds no rows of numbers"),
            ));
        }
        Ok(FemCsv { rows, cols, data })
    }
}

fn first_content(text: &str) -> usize {
    text.lines()
        .position(|l| !l.trim().is_empty() && !l.trim().starts_with('#'))
        .unwrap_or(0)
}

impl Operator for FemCsv {
    fn name(&self) -> &str {
        "fem.csv"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity("fem.csv", inputs, 0)?;
        Ok(vec![Shape::new(&[self.rows, self.cols])])
    }

    fn forward(&self, _: &[&Tensor], out: &mut [Tensor], _: bool) -> Result<Saved, OpError> {
        out[0].data_mut().copy_from_slice(&self.data);
        Ok(None)
    }

    fn uses(&self, _: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        _: &DerivArgs<'_>,
        _: &mut [Tensor],
        _: &[bool],
    ) -> Result<InputCotangents, OpError> {
        Ok(InputCotangents::new())
    }

    fn jvp(&self, args: &DerivArgs<'_>, _: &[Option<&Tensor>]) -> Result<OutputTangents, OpError> {
        Ok(std::iter::once(args.zeros(args.output_shape(0))).collect())
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

/// The finite element of `fem.solve` (attribute `element`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Element {
    /// Linear 4-node tetrahedra (`"p1"`, the default).
    #[default]
    P1,
    /// Quadratic 10-node tetrahedra with mid-edge nodes (`"p2"`).
    P2,
}

impl Element {
    /// Parses the attribute value; an error names the operator and the allowed values.
    pub fn parse(op: &str, s: &str) -> Result<Element, OpError> {
        match s {
            "p1" => Ok(Element::P1),
            "p2" => Ok(Element::P2),
            _ => Err(OpError::invalid(
                op,
                format!("`element` must be \"p1\" or \"p2\", got \"{s}\""),
            )),
        }
    }
}

/// Configuration of `fem.solve` (everything but the tensor inputs).
#[derive(Clone, Debug, PartialEq)]
pub struct SolveConfig {
    /// The mesh.
    pub source: MeshSource,
    /// Coordinate scale of the mesh file (1e-3 for millimetres).
    pub scale: f64,
    /// Physical surface tags loaded by `+p`.
    pub plus: Vec<i32>,
    /// Physical surface tags loaded by `-p`.
    pub minus: Vec<i32>,
    /// Boxes (6 numbers each, scaled coordinates) whose nodes are clamped.
    pub fix_box: Vec<f64>,
    /// Physical surface tags whose nodes are clamped.
    pub fix_tags: Vec<i32>,
    /// Sliding supports: one displacement component held at zero (symmetry planes).
    pub rollers: Rollers,
    /// Dead body force per unit reference volume (N/m^3): 3 numbers for every material,
    /// or 3 per material; empty: none.
    pub body_force: Vec<f64>,
    /// Physical surface tags loaded by a dead traction (per unit reference area).
    pub traction_tags: Vec<i32>,
    /// The traction vector (Pa) of each of `traction_tags`, 3 numbers per tag.
    pub traction: Vec<f64>,
    /// Boxes whose cells (all four nodes inside) are material 1.
    pub stiff_box: Vec<f64>,
    /// Newton settings.
    pub settings: NewtonSettings,
    /// VTK output path (empty: none).
    pub vtk: String,
    /// The finite element.
    pub element: Element,
}

/// Sliding supports of `fem.solve`: nodes whose displacement is held at zero in one
/// coordinate direction only (symmetry planes, rollers).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rollers {
    /// Physical surface tags of groups lying in planes perpendicular to one of x, y, z
    /// (one plane or several parallel ones): each node of a group is held along it.
    pub tags: Vec<i32>,
    /// Boxes (6 numbers each, scaled coordinates): their nodes are held in the
    /// direction `dirs[k]` of box `k`.
    pub boxes: Vec<f64>,
    /// The held component (0 = x, 1 = y, 2 = z) of each box.
    pub dirs: Vec<i64>,
}

/// The coordinate axis perpendicular to every triangle of `tris`, or why there is none:
/// the group of a roller must lie in planes `x = c`, `y = c` or `z = c` (one plane, or
/// several parallel ones such as both end faces of a bar).
fn plane_axis(nodes: &[[f64; 3]], tris: &[[usize; 3]], tag: i32) -> Result<usize, String> {
    use super::mesh::{cross, dot, sub};
    let mut axis = None;
    for t in tris {
        let n = cross(sub(nodes[t[1]], nodes[t[0]]), sub(nodes[t[2]], nodes[t[0]]));
        let len = dot(n, n).sqrt();
        let d = (0..3)
            .max_by(|&a, &b| n[a].abs().total_cmp(&n[b].abs()))
            .unwrap_or(0);
        let tilted = (0..3).any(|k| k != d && n[k].abs() > 1e-9 * len);
        if tilted || axis.is_some_and(|a| a != d) || len == 0.0 {
            return Err(format!(
                "`roller_tags`: surface group {tag} does not lie in planes perpendicular to one of x, y, z (a triangle's normal is [{:.3}, {:.3}, {:.3}]); use `roller_box` with `roller_dirs` for other node sets",
                n[0] / len.max(f64::MIN_POSITIVE),
                n[1] / len.max(f64::MIN_POSITIVE),
                n[2] / len.max(f64::MIN_POSITIVE)
            ));
        }
        axis = Some(d);
    }
    axis.ok_or_else(|| format!("`roller_tags`: surface group {tag} has no triangles"))
}

/// The mesh and the problem built from a [`SolveConfig`].
#[derive(Debug)]
pub struct Setup {
    /// The (scaled) mesh.
    pub mesh: Mesh,
    /// The problem.
    pub problem: Problem,
    /// VTK output path (empty: none).
    pub vtk: String,
}

fn in_box(b: &[f64], p: &[f64; 3]) -> bool {
    (0..3).all(|d| p[d] >= b[2 * d] && p[d] <= b[2 * d + 1])
}

impl Setup {
    /// Loads the mesh and builds the problem.
    pub fn new(c: &SolveConfig) -> Result<Setup, OpError> {
        let op = "fem.solve";
        let mesh = load_mesh(op, &c.source, c.scale)?;
        Setup::from_mesh(mesh, c)
    }

    /// Builds the problem on a loaded (scaled) mesh.
    pub fn from_mesh(mesh: Mesh, c: &SolveConfig) -> Result<Setup, OpError> {
        let op = "fem.solve";
        for (name, b) in [
            ("fix_box", &c.fix_box),
            ("stiff_box", &c.stiff_box),
            ("roller_box", &c.rollers.boxes),
        ] {
            if b.len() % 6 != 0 {
                return Err(OpError::invalid(
                    op,
                    format!(
                        "`{name}` takes 6 numbers per box (xmin, xmax, ymin, ymax, zmin, zmax), got {}",
                        b.len()
                    ),
                ));
            }
        }
        let tags: Vec<i32> = {
            let mut t = mesh.tri_tags.clone();
            t.sort_unstable();
            t.dedup();
            t
        };
        if c.rollers.dirs.len() != c.rollers.boxes.len() / 6
            || c.rollers.dirs.iter().any(|d| !(0..3).contains(d))
        {
            return Err(OpError::invalid(
                op,
                format!(
                    "`roller_dirs` takes one component (0 = x, 1 = y, 2 = z) per `roller_box` box: {} box(es), got {:?}",
                    c.rollers.boxes.len() / 6,
                    c.rollers.dirs
                ),
            ));
        }
        for &t in c
            .plus
            .iter()
            .chain(&c.minus)
            .chain(&c.fix_tags)
            .chain(&c.rollers.tags)
            .chain(&c.traction_tags)
        {
            if !tags.contains(&t) {
                return Err(OpError::invalid(
                    op,
                    format!(
                        "the mesh has no surface group {t} (it has: {})",
                        mesh.group_list(2)
                    ),
                ));
            }
        }
        let mut faces = Vec::new();
        for (tri, tag) in mesh.tris.iter().zip(&mesh.tri_tags) {
            if c.plus.contains(tag) {
                faces.push((*tri, 1.0));
            }
            if c.minus.contains(tag) {
                faces.push((*tri, -1.0));
            }
        }
        // The quadratic topology: supports also on the mid-edge nodes (where the lifted
        // coordinates put them) inside the boxes and on the edges of tagged triangles.
        // A second-order file's edge nodes curve the quadratic elements.
        let topo = (c.element == Element::P2).then(|| {
            let mut t = Topology::new(mesh.nodes.len(), &mesh.tets);
            t.curve(&mesh.nodes, &mesh.edge_nodes);
            t
        });
        let all_nodes: Vec<[f64; 3]> = match &topo {
            None => mesh.nodes.clone(),
            Some(t) => {
                let flat: Vec<f64> = mesh.nodes.iter().flatten().copied().collect();
                t.lift(&flat)
                    .chunks(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect()
            }
        };
        // Held components of every node: clamps hold all three, rollers one.
        let mut fixed = vec![[false; 3]; all_nodes.len()];
        let mut hold_box = |b: &[f64], dirs: &[usize]| {
            for (i, p) in all_nodes.iter().enumerate() {
                if in_box(b, p) {
                    for &d in dirs {
                        fixed[i][d] = true;
                    }
                }
            }
        };
        for b in c.fix_box.chunks(6) {
            hold_box(b, &[0, 1, 2]);
        }
        for (b, &d) in c.rollers.boxes.chunks(6).zip(&c.rollers.dirs) {
            hold_box(b, &[d as usize]);
        }
        let mut hold_tag = |tag: i32, dirs: &[usize]| {
            for (tri, _) in mesh
                .tris
                .iter()
                .zip(&mesh.tri_tags)
                .filter(|(_, g)| **g == tag)
            {
                let mut nodes = tri.to_vec();
                if let Some(t) = &topo {
                    for (a, b) in [(0, 1), (1, 2), (2, 0)] {
                        nodes.extend(t.mid(tri[a], tri[b]));
                    }
                }
                for n in nodes {
                    for &d in dirs {
                        fixed[n][d] = true;
                    }
                }
            }
        };
        for &tag in &c.fix_tags {
            hold_tag(tag, &[0, 1, 2]);
        }
        for &tag in &c.rollers.tags {
            let tris: Vec<[usize; 3]> = mesh
                .tris
                .iter()
                .zip(&mesh.tri_tags)
                .filter(|(_, g)| **g == tag)
                .map(|(t, _)| *t)
                .collect();
            let axis = plane_axis(&mesh.nodes, &tris, tag).map_err(|m| OpError::invalid(op, m))?;
            hold_tag(tag, &[axis]);
        }
        if !fixed.iter().any(|f| f.iter().any(|&h| h)) {
            return Err(OpError::invalid(
                op,
                "no node is supported: give `fix_box`, `fix_tags`, `roller_tags` or `roller_box` that select nodes (the solid would move rigidly)",
            ));
        }
        let supports: Vec<Support> = fixed
            .iter()
            .enumerate()
            .flat_map(|(n, f)| {
                (0..3).filter(|&d| f[d]).map(move |d| Support {
                    node: n,
                    dir: d,
                    value: 0.0,
                })
            })
            .collect();
        let n_materials = if c.stiff_box.is_empty() { 1 } else { 2 };
        let material: Vec<usize> = mesh
            .tets
            .iter()
            .map(|t| {
                let stiff = c
                    .stiff_box
                    .chunks(6)
                    .any(|b| t.iter().all(|&n| in_box(b, &mesh.nodes[n])));
                usize::from(stiff)
            })
            .collect();
        let ends = end_faces(&mesh);
        let body: Vec<[f64; 3]> = match c.body_force.len() {
            0 => Vec::new(),
            3 => vec![[c.body_force[0], c.body_force[1], c.body_force[2]]; n_materials],
            k if k == 3 * n_materials => {
                c.body_force.chunks(3).map(|v| [v[0], v[1], v[2]]).collect()
            }
            k => {
                return Err(OpError::invalid(
                    op,
                    format!(
                        "`body_force` takes 3 numbers (one vector for every material) or 3 per material ({} for {n_materials} materials), got {k}",
                        3 * n_materials
                    ),
                ));
            }
        };
        if body.iter().flatten().any(|v| !v.is_finite()) {
            return Err(OpError::invalid(
                op,
                format!("`body_force` must be finite, got {:?}", c.body_force),
            ));
        }
        let mut problem = Problem::with_element(
            &mesh,
            topo,
            material,
            n_materials,
            faces,
            supports,
            ends,
            c.settings.clone(),
        )
        .map_err(|e| e.at(op))?;
        problem.body = body;
        if c.traction.len() != 3 * c.traction_tags.len()
            || c.traction.iter().any(|v| !v.is_finite())
        {
            return Err(OpError::invalid(
                op,
                format!(
                    "`traction` takes 3 finite numbers (a vector in Pa) per `traction_tags` tag: {} tag(s), got {:?}",
                    c.traction_tags.len(),
                    c.traction
                ),
            ));
        }
        for (tag, tau) in c.traction_tags.iter().zip(c.traction.chunks(3)) {
            for (tri, _) in mesh
                .tris
                .iter()
                .zip(&mesh.tri_tags)
                .filter(|(_, g)| *g == tag)
            {
                problem.tractions.push((*tri, [tau[0], tau[1], tau[2]]));
            }
        }
        Ok(Setup {
            mesh,
            problem,
            vtk: c.vtk.clone(),
        })
    }
}

/// Nodes on the planes x = min x and x = max x (within 1e-6 of the length).
pub fn end_faces(mesh: &Mesh) -> (Vec<usize>, Vec<usize>) {
    let (lo, hi) = mesh.bounds();
    let tol = 1e-6 * (hi[0] - lo[0]);
    let back = (0..mesh.nodes.len())
        .filter(|&i| mesh.nodes[i][0] <= lo[0] + tol)
        .collect();
    let front = (0..mesh.nodes.len())
        .filter(|&i| mesh.nodes[i][0] >= hi[0] - tol)
        .collect();
    (back, front)
}

/// `fem.solve`.
#[derive(Debug)]
pub struct FemSolve {
    setup: Arc<Setup>,
    /// Warm start across evaluations: the pressures and converged displacements of the
    /// last successful forward evaluation (`None` when warm starts are off).
    last: Option<Mutex<Option<LastSolve>>>,
}

/// The last converged state, the start of the next evaluation's Newton iterations.
#[derive(Debug, Clone)]
struct LastSolve {
    p: Vec<f64>,
    u: Vec<Vec<f64>>,
}

/// State saved for the derivatives: per pressure level, the converged displacements and
/// the factorized tangent there.
struct SolveSaved {
    levels: Vec<(Vec<f64>, Factor)>,
}

impl FemSolve {
    /// An operator on a prepared setup.
    pub fn new(setup: Arc<Setup>) -> Self {
        FemSolve { setup, last: None }
    }

    /// With `on`, every evaluation starts Newton from the previous evaluation's converged
    /// displacements (load stepping from its pressure to the new one), falling back to
    /// the cold start from zero when that fails. Successive designs of an optimization
    /// are close, so a warm start needs a few Newton iterations instead of a full solve.
    /// The result is the converged solution either way (to the solver's tolerance), but
    /// its last digits depend on the previous evaluation: a given sequence of evaluations
    /// is reproducible, a single evaluation out of sequence agrees to about `rtol`.
    pub fn with_warm_start(mut self, on: bool) -> Self {
        self.last = on.then(|| Mutex::new(None));
        self
    }

    /// Solves every level from the previous evaluation's state, if there is a usable one.
    fn solve_warm(
        &self,
        x: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: &[f64],
        stats: &mut Stats,
    ) -> Option<Vec<Vec<f64>>> {
        let last = self.last.as_ref()?.lock().ok()?.clone()?;
        if last.p.len() != p.len() {
            return None;
        }
        let pr = &self.setup.problem;
        let mut out = Vec::with_capacity(p.len());
        for (k, &pk) in p.iter().enumerate() {
            let start = Some((last.u[k].as_slice(), last.p[k], 1.0));
            out.push(pr.solve(x, mu, lam, pk, start, stats).ok()?.u);
        }
        Some(out)
    }

    /// The setup.
    pub fn setup(&self) -> &Setup {
        &self.setup
    }

    /// Number of nodes of `X` (the mesh's, without mid-edge nodes).
    fn n_corner(&self) -> usize {
        self.setup.mesh.nodes.len()
    }

    /// The problem's node coordinates from `X`: `X` itself (P1) or with the mid-edge
    /// nodes appended (P2).
    pub fn lift<'a>(&self, x: &'a [f64]) -> Cow<'a, [f64]> {
        match &self.setup.problem.quad {
            None => Cow::Borrowed(x),
            Some(q) => Cow::Owned(q.topo.lift(x)),
        }
    }

    /// The derivative of [`FemSolve::lift`] along a tangent of `X` (the mid nodes'
    /// offsets are constants).
    fn lift_tangent<'a>(&self, dx: &'a [f64]) -> Cow<'a, [f64]> {
        match &self.setup.problem.quad {
            None => Cow::Borrowed(dx),
            Some(q) => Cow::Owned(q.topo.lift_tangent(dx)),
        }
    }

    /// The transpose of [`FemSolve::lift`] on a gradient.
    fn reduce(&self, g: Vec<f64>) -> Vec<f64> {
        match &self.setup.problem.quad {
            None => g,
            Some(q) => q.topo.reduce(&g),
        }
    }

    fn check_inputs(
        &self,
        x: &Tensor,
        mu: &Tensor,
        lam: &Tensor,
        p: &Tensor,
    ) -> Result<(), OpError> {
        let op = "fem.solve";
        for (name, t) in [("X", x), ("mu", mu), ("lambda", lam), ("p", p)] {
            if let Some(v) = t.data().iter().find(|v| !v.is_finite()) {
                return Err(OpError::invalid(
                    op,
                    format!("input `{name}` holds a non-finite value ({v})"),
                ));
            }
        }
        if let Some(m) = mu.data().iter().find(|&&m| m <= 0.0) {
            return Err(OpError::invalid(
                op,
                format!("the shear modulus mu must be positive, got {m}"),
            ));
        }
        if let Some(l) = lam.data().iter().find(|&&l| l < 0.0) {
            return Err(OpError::invalid(
                op,
                format!("lambda must be non-negative, got {l}"),
            ));
        }
        Ok(())
    }

    /// Solves every pressure level; returns the displacements per level.
    pub fn solve_levels(
        &self,
        x: &[f64],
        mu: &[f64],
        lam: &[f64],
        p: &[f64],
        stats: &mut Stats,
    ) -> Result<Vec<Vec<f64>>, OpError> {
        let pr = &self.setup.problem;
        let mut order: Vec<usize> = (0..p.len()).collect();
        order.sort_by(|&a, &b| p[a].abs().total_cmp(&p[b].abs()));
        let mut out = vec![Vec::new(); p.len()];
        let mut prev: Option<(Vec<f64>, f64)> = None;
        for &k in &order {
            let start = match &prev {
                Some((u, pp)) if pp.signum() == p[k].signum() || *pp == 0.0 => {
                    Some((u.as_slice(), *pp, 1.0))
                }
                _ => None,
            };
            let sol = pr
                .solve(x, mu, lam, p[k], start, stats)
                .map_err(|f| f.at("fem.solve"))?;
            prev = Some((sol.u.clone(), p[k]));
            out[k] = sol.u;
        }
        Ok(out)
    }
}

impl Operator for FemSolve {
    fn name(&self) -> &str {
        "fem.solve"
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        let op = "fem.solve";
        expect_arity(op, inputs, 4)?;
        let n = self.n_corner();
        let m = self.setup.problem.n_materials;
        if inputs[0].dims() != [n, 3] {
            return Err(OpError::shape(
                op,
                inputs,
                format!("X must have shape [{n}, 3] (the mesh's nodes)"),
            ));
        }
        for (i, name) in [(1, "mu"), (2, "lambda")] {
            if inputs[i].dims() != [m] {
                return Err(OpError::shape(
                    op,
                    inputs,
                    format!("`{name}` must have shape [{m}] (one value per material)"),
                ));
            }
        }
        match inputs[3].dims() {
            [] => Ok(vec![Shape::new(&[n, 3]), Shape::scalar(), Shape::scalar()]),
            [k] if *k > 0 => Ok(vec![
                Shape::new(&[*k, n, 3]),
                Shape::new(&[*k]),
                Shape::new(&[*k]),
            ]),
            _ => Err(OpError::shape(
                op,
                inputs,
                "the pressure p must be a scalar or a vector [K]",
            )),
        }
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        out: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let (x, mu, lam, p) = (inputs[0], inputs[1], inputs[2], inputs[3]);
        self.check_inputs(x, mu, lam, p)?;
        let pr = &self.setup.problem;
        let mut stats = Stats::default();
        let xf = self.lift(x.data());
        let us = match self.solve_warm(&xf, mu.data(), lam.data(), p.data(), &mut stats) {
            Some(us) => us,
            None => self.solve_levels(&xf, mu.data(), lam.data(), p.data(), &mut stats)?,
        };
        if let Some(last) = &self.last
            && let Ok(mut g) = last.lock()
        {
            *g = Some(LastSolve {
                p: p.data().to_vec(),
                u: us.clone(),
            });
        }
        let nd = 3 * self.n_corner();
        let mut levels = Vec::new();
        for (k, u) in us.iter().enumerate() {
            out[0].data_mut()[k * nd..(k + 1) * nd].copy_from_slice(&u[..nd]);
            out[1].data_mut()[k] = pr.bending_angle(&xf, u, None);
            out[2].data_mut()[k] = pr.work(&xf, u, p.data()[k], None).0;
            if !self.setup.vtk.is_empty() {
                let path = if us.len() == 1 {
                    self.setup.vtk.clone()
                } else {
                    vtk::numbered(&self.setup.vtk, k)
                };
                let st = pr
                    .stresses(&xf, u, mu.data(), lam.data())
                    .map_err(|e| e.at("fem.solve"))?;
                vtk::write(
                    Path::new(&path),
                    &self.setup.mesh.tets,
                    x.data(),
                    &u[..nd],
                    &st,
                    &pr.material,
                )
                .map_err(|e| {
                    OpError::invalid("fem.solve", format!("cannot write `{path}`: {e}"))
                })?;
            }
            if save {
                let f = pr
                    .factor_at(&xf, u, mu.data(), lam.data(), p.data()[k])
                    .map_err(|e| e.context("converged tangent").at("fem.solve"))?;
                levels.push((u.clone(), f));
            }
        }
        Ok(save.then(|| Box::new(SolveSaved { levels }) as Box<dyn std::any::Any + Send + Sync>))
    }

    fn uses(&self, _: &[bool]) -> Uses {
        Uses::INPUTS
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let saved = args.saved::<SolveSaved>()?;
        let pr = &self.setup.problem;
        let (x, mu, lam, p) = (
            args.input(0)?.data(),
            args.input(1)?.data(),
            args.input(2)?.data(),
            args.input(3)?.data(),
        );
        let xf = self.lift(x);
        let x: &[f64] = &xf;
        let nd = 3 * self.n_corner();
        let nf = 3 * pr.n_nodes;
        let mut gx = vec![0.0; nf];
        let mut gmu = vec![0.0; mu.len()];
        let mut glam = vec![0.0; lam.len()];
        let mut gp = vec![0.0; p.len()];
        for (k, (u, fac)) in saved.levels.iter().enumerate() {
            let mut gu = cot[0].data()[k * nd..(k + 1) * nd].to_vec();
            gu.resize(nf, 0.0);
            let wa = cot[1].data()[k];
            let ww = cot[2].data()[k];
            if wa != 0.0 {
                pr.bending_angle(x, u, Some((&mut gu, &mut gx, wa)));
            }
            if ww != 0.0 {
                let (_, dwdp) = pr.work(x, u, p[k], Some((&mut gu, &mut gx, ww)));
                gp[k] += ww * dwdp;
            }
            let mut lf = pr.restrict(&gu);
            if lf.iter().all(|v| *v == 0.0) {
                continue;
            }
            fac.solve(&mut lf, true);
            let neg: Vec<f64> = pr.prolong(&lf).iter().map(|v| -v).collect();
            gp[k] += pr
                .residual_vjp(x, u, mu, lam, p[k], &neg, &mut gx, &mut gmu, &mut glam)
                .map_err(|e| e.at("fem.solve"))?;
        }
        let shape = |i: usize| args.input_shape(i).clone();
        let t = |i: usize, v: Vec<f64>| -> Result<Option<Tensor>, OpError> {
            Ok(if wanted[i] {
                Some(Tensor::new(shape(i), v)?)
            } else {
                None
            })
        };
        let gx = self.reduce(gx);
        Ok([t(0, gx)?, t(1, gmu)?, t(2, glam)?, t(3, gp)?]
            .into_iter()
            .collect())
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let saved = args.saved::<SolveSaved>()?;
        let pr = &self.setup.problem;
        let (x, mu, lam, p) = (
            args.input(0)?.data(),
            args.input(1)?.data(),
            args.input(2)?.data(),
            args.input(3)?.data(),
        );
        let xf = self.lift(x);
        let x: &[f64] = &xf;
        let nd = 3 * self.n_corner();
        let kk = saved.levels.len();
        let mut du_all = vec![0.0; kk * nd];
        let mut da = vec![0.0; kk];
        let mut dw = vec![0.0; kk];
        let dxf = tan[0].map(|t| self.lift_tangent(t.data()));
        let dx = dxf.as_deref();
        for (k, (u, fac)) in saved.levels.iter().enumerate() {
            let dp = tan[3].map_or(0.0, |t| t.data()[k]);
            let r = pr
                .residual_jvp(
                    x,
                    u,
                    mu,
                    lam,
                    p[k],
                    dx,
                    tan[1].map(|t| t.data()),
                    tan[2].map(|t| t.data()),
                    dp,
                )
                .map_err(|e| e.at("fem.solve"))?;
            let mut rf = pr.restrict(&r);
            fac.solve(&mut rf, false);
            let du: Vec<f64> = pr.prolong(&rf).iter().map(|v| -v).collect();
            da[k] = pr.bending_angle_jvp(x, u, &du, dx);
            dw[k] = pr.work_jvp(x, u, p[k], &du, dx, dp);
            du_all[k * nd..(k + 1) * nd].copy_from_slice(&du[..nd]);
        }
        Ok([
            Tensor::new(args.output_shape(0).clone(), du_all)?,
            Tensor::new(args.output_shape(1).clone(), da)?,
            Tensor::new(args.output_shape(2).clone(), dw)?,
        ]
        .into_iter()
        .collect())
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

/// Reads the `fem.solve` attributes.
pub fn solve_config(a: &Attrs) -> Result<SolveConfig, OpError> {
    let op = "fem.solve";
    let tags = |name: &str| -> Result<Vec<i32>, OpError> {
        a.ints(op, name)?
            .into_iter()
            .map(|t| {
                i32::try_from(t)
                    .map_err(|_| OpError::invalid(op, format!("`{name}`: tag {t} is out of range")))
            })
            .collect()
    };
    let int = |name: &str, lo: i64| -> Result<usize, OpError> {
        let v = a.int(op, name)?;
        if v < lo {
            return Err(OpError::invalid(
                op,
                format!("`{name}` must be at least {lo}, got {v}"),
            ));
        }
        Ok(v as usize)
    };
    let rtol = a.float(op, "rtol")?;
    if !(rtol > 0.0 && rtol < 1.0) {
        return Err(OpError::invalid(
            op,
            format!("`rtol` must be in (0, 1), got {rtol}"),
        ));
    }
    Ok(SolveConfig {
        source: mesh_source(op, a)?,
        scale: a.float(op, "length_scale")?,
        plus: tags("plus")?,
        minus: tags("minus")?,
        fix_box: a.floats(op, "fix_box")?,
        fix_tags: tags("fix_tags")?,
        body_force: a.floats(op, "body_force")?,
        traction_tags: tags("traction_tags")?,
        traction: a.floats(op, "traction")?,
        rollers: Rollers {
            tags: tags("roller_tags")?,
            boxes: a.floats(op, "roller_box")?,
            dirs: a.ints(op, "roller_dirs")?,
        },
        stiff_box: a.floats(op, "stiff_box")?,
        settings: NewtonSettings {
            steps: int("steps", 1)?,
            max_iter: int("max_iter", 1)?,
            rtol,
            max_cuts: int("max_cuts", 0)?,
            max_total: int("max_total", 1)?,
            max_seconds: {
                let v = a.float(op, "max_seconds")?;
                if v.is_nan() || v <= 0.0 {
                    return Err(OpError::invalid(
                        op,
                        format!("`max_seconds` must be positive, got {v}"),
                    ));
                }
                v
            },
        },
        vtk: a.str(op, "vtk")?.to_string(),
        element: Element::parse(op, a.str(op, "element")?)?,
    })
}

/// Registers `fem.nodes`, `fem.solve` and `fem.csv`.
pub fn register(r: &mut Registry) -> Result<(), OpError> {
    r.register(OpInfo::new(
        "fem.nodes",
        "node coordinates [N, 3] of a Gmsh tetrahedral mesh or a structured box mesh (scaled)",
        Arity::Fixed(vec![]),
        mesh_attrs(),
        |a| {
            let src = mesh_source("fem.nodes", a)?;
            let m = load_mesh("fem.nodes", &src, a.float("fem.nodes", "length_scale")?)?;
            Ok(Arc::new(FemNodes { nodes: m.nodes }) as Arc<dyn Operator>)
        },
    ))?;
    let mut attrs = mesh_attrs();
    attrs.extend([
        AttrSpec::optional("plus", AttrKind::Ints, Attr::Ints(vec![])),
        AttrSpec::optional("minus", AttrKind::Ints, Attr::Ints(vec![])),
        AttrSpec::optional("fix_box", AttrKind::Floats, Attr::Floats(vec![])),
        AttrSpec::optional("fix_tags", AttrKind::Ints, Attr::Ints(vec![])),
        AttrSpec::optional("roller_tags", AttrKind::Ints, Attr::Ints(vec![])),
        AttrSpec::optional("roller_box", AttrKind::Floats, Attr::Floats(vec![])),
        AttrSpec::optional("roller_dirs", AttrKind::Ints, Attr::Ints(vec![])),
        AttrSpec::optional("traction_tags", AttrKind::Ints, Attr::Ints(vec![])),
        AttrSpec::optional("traction", AttrKind::Floats, Attr::Floats(vec![]))
            .with_unit(AttrUnit::Is(Dim::PASCAL)),
        AttrSpec::optional("body_force", AttrKind::Floats, Attr::Floats(vec![]))
            .with_unit(AttrUnit::Is(Dim::PASCAL.div(Dim::METRE))),
        AttrSpec::optional("stiff_box", AttrKind::Floats, Attr::Floats(vec![])),
        AttrSpec::optional("steps", AttrKind::Int, Attr::Int(1)),
        AttrSpec::optional("max_iter", AttrKind::Int, Attr::Int(20)),
        AttrSpec::optional("rtol", AttrKind::Float, Attr::Float(1e-10)),
        AttrSpec::optional("max_cuts", AttrKind::Int, Attr::Int(10)),
        AttrSpec::optional("max_total", AttrKind::Int, Attr::Int(400)),
        AttrSpec::optional("max_seconds", AttrKind::Float, Attr::Float(50.0))
            .with_unit(AttrUnit::Is(Dim::SECOND)),
        AttrSpec::optional("vtk", AttrKind::Str, Attr::Str(String::new())),
        AttrSpec::optional("warm_start", AttrKind::Int, Attr::Int(0)),
        AttrSpec::optional("element", AttrKind::Str, Attr::Str("p1".into())),
    ]);
    r.register(
        OpInfo::new(
            "fem.solve",
            "static nonlinear Neo-Hookean solid with follower chamber pressure (exact adjoint)",
            Arity::Fixed(vec!["X", "mu", "lambda", "p"]),
            attrs,
            |a| {
                let c = solve_config(a)?;
                let warm = match a.int("fem.solve", "warm_start")? {
                    0 => false,
                    1 => true,
                    v => {
                        return Err(OpError::invalid(
                            "fem.solve",
                            format!("`warm_start` must be 0 or 1, got {v}"),
                        ));
                    }
                };
                let op = FemSolve::new(Arc::new(Setup::new(&c)?)).with_warm_start(warm);
                Ok(Arc::new(op) as Arc<dyn Operator>)
            },
        )
        .with_outputs(&["displacement", "angle", "work"]),
    )?;
    r.register(OpInfo::new(
        "fem.csv",
        "a CSV file of numbers as a [rows, cols] tensor (header line skipped)",
        Arity::Fixed(vec![]),
        vec![AttrSpec::required("file", AttrKind::Path)],
        |a| Ok(Arc::new(FemCsv::read(a.str("fem.csv", "file")?)?) as Arc<dyn Operator>),
    ))?;
    // Units: coordinates and displacements in m, moduli and pressure in Pa, the bending
    // angle in rad (dimensionless), the pressure's work in J; a CSV's numbers carry none.
    // A plain number is read as SI.
    use eel_runtime::{Dim, InUnit as I, OutUnit as O, UnitSig, Units};
    let pa = I::Is(Dim::PASCAL);
    r.declare_units(
        "fem.nodes",
        Units::Sig(UnitSig::new(&[], &[O::Is(Dim::METRE)])),
    )?;
    r.declare_units(
        "fem.solve",
        Units::Sig(UnitSig::new(
            &[I::Is(Dim::METRE), pa, pa, pa],
            &[O::Is(Dim::METRE), O::Is(Dim::NONE), O::Is(Dim::JOULE)],
        )),
    )?;
    Ok(())
}
