//! Tetrahedral meshes: a reader for Gmsh `.msh` files (formats 4.1 and 2.2, ASCII or
//! binary) with physical groups, and a structured box mesher for tests.
//!
//! A [`Mesh`] holds node coordinates, linear tetrahedra (positively oriented: the reader
//! swaps two nodes of a tetrahedron with negative volume), the physical tag of each
//! tetrahedron, and the triangles of the physical surface groups with their tags. Only
//! nodes used by a tetrahedron are kept (in file order), so every node carries stiffness.
//!
//! Supported element types: points (15) and lines (1, 8) are skipped; triangles (2, and
//! the 6-node 9) and tetrahedra (4, and the 10-node 11) are read by their corner nodes,
//! which Gmsh writes first, so a second-order mesh gives the linear mesh of its vertices,
//! and its tetrahedra's edge nodes are kept by edge in [`Mesh::edge_nodes`] (where
//! `fem.solve`'s `element = "p2"` places its mid nodes). Anything else (hexahedra, prisms, pyramids, quads,
//! higher orders) is an error naming the type and the line. Partitioned meshes are errors
//! too. Binary files go through `mesh_binary` into the same checks.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

/// A tetrahedral mesh with tagged boundary triangles.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    /// Node coordinates.
    pub nodes: Vec<[f64; 3]>,
    /// Tetrahedra (node indices, positively oriented).
    pub tets: Vec<[usize; 4]>,
    /// Physical tag of each tetrahedron (0 if it belongs to no physical group).
    pub tet_tags: Vec<i32>,
    /// Triangles of physical surface groups (node indices, as written in the file).
    pub tris: Vec<[usize; 3]>,
    /// Physical tag of each triangle (a triangle in two groups appears twice).
    pub tri_tags: Vec<i32>,
    /// Physical names: (dimension, tag, name).
    pub physical_names: Vec<(usize, i32, String)>,
    /// The edge nodes of a second-order file's 10-node tetrahedra: each edge's corner
    /// nodes (ascending) and the edge node's coordinates, which lie off the straight
    /// edge where the mesh follows a curved boundary (empty for a first-order mesh).
    pub edge_nodes: Vec<([usize; 2], [f64; 3])>,
    /// The file defines no physical groups, so the tags of `tet_tags` and `tri_tags` are
    /// Gmsh's elementary entity tags (the volumes and surfaces of the geometry), and
    /// every triangle of the file is kept.
    pub entity_tags: bool,
}

/// A malformed or unsupported mesh file.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshError {
    /// 1-based line number (0 if the problem is not tied to a line).
    pub line: usize,
    /// What was wrong or expected.
    pub message: String,
}

impl fmt::Display for MeshError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line > 0 {
            write!(f, "line {}: {}", self.line, self.message)
        } else {
            f.write_str(&self.message)
        }
    }
}

impl std::error::Error for MeshError {}

fn err<T>(line: usize, message: impl Into<String>) -> Result<T, MeshError> {
    Err(MeshError {
        line,
        message: message.into(),
    })
}

/// A cursor over the lines of a file, skipping blank lines.
struct Lines<'a> {
    lines: Vec<&'a str>,
    pos: usize,
}

impl<'a> Lines<'a> {
    fn new(text: &'a str) -> Self {
        Lines {
            lines: text.lines().collect(),
            pos: 0,
        }
    }

    /// The next non-blank line and its 1-based number.
    fn next(&mut self, what: &str) -> Result<(usize, &'a str), MeshError> {
        while self.pos < self.lines.len() {
            let l = self.lines[self.pos].trim();
            self.pos += 1;
            if !l.is_empty() {
                return Ok((self.pos, l));
            }
        }
        err(
            self.lines.len(),
            format!("unexpected end of file, expected {what}"),
        )
    }

    fn expect(&mut self, tag: &str) -> Result<(), MeshError> {
        let (n, l) = self.next(tag)?;
        if l == tag {
            Ok(())
        } else {
            err(n, format!("expected `{tag}`, found `{}`", clip(l)))
        }
    }

    /// Skips to the line after `$End<name>`.
    fn skip_section(&mut self, name: &str) -> Result<(), MeshError> {
        let end = format!("$End{name}");
        loop {
            let (_, l) = self.next(&end)?;
            if l == end {
                return Ok(());
            }
        }
    }
}

pub(crate) fn clip(s: &str) -> String {
    if s.chars().count() > 40 {
        format!("{}...", s.chars().take(40).collect::<String>())
    } else {
        s.to_string()
    }
}

/// Volume over the cube of the longest edge below which a tetrahedron is degenerate (a
/// regular one has 0.118).
const MIN_SHAPE: f64 = 1e-10;

/// The largest node coordinate magnitude accepted: volumes are cubes of lengths, so
/// coordinates much beyond this overflow to infinity in the element computations.
pub const MAX_COORDINATE: f64 = 1e75;

/// Why coordinates `x` cannot be a node's, if they cannot.
pub(crate) fn bad_coordinates(x: &[f64]) -> Option<String> {
    if x.iter().any(|v| !v.is_finite()) {
        return Some("non-finite coordinates".into());
    }
    let big = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    (big > MAX_COORDINATE).then(|| {
        format!(
            "a coordinate of magnitude {big:.3e}, beyond the {MAX_COORDINATE:e} that element volumes can be computed with (lengths cubed overflow)"
        )
    })
}

/// The six edges of a tetrahedron.
fn edges_of(t: &[usize; 4]) -> [(usize, usize); 6] {
    [
        (t[0], t[1]),
        (t[0], t[2]),
        (t[0], t[3]),
        (t[1], t[2]),
        (t[1], t[3]),
        (t[2], t[3]),
    ]
}

/// A tangled mesh is refused: a face shared by more than two tetrahedra. (Two neighbours
/// on the same side of their shared face overlap too, but the actuator module's mesh has
/// 67 such faces among 47,020 tetrahedra, so that alone is not refused.) `lines` are the
/// elements' lines in the file.
fn check_tangles(mesh: &Mesh, lines: &[usize]) -> Result<(), MeshError> {
    let mut faces: HashMap<[usize; 3], u8> = HashMap::with_capacity(2 * mesh.tets.len());
    for (e, t) in mesh.tets.iter().enumerate() {
        for f in FACES {
            let mut key = [t[f[0]], t[f[1]], t[f[2]]];
            key.sort_unstable();
            let count = faces.entry(key).or_insert(0);
            *count += 1;
            if *count > 2 {
                return err(
                    lines[e],
                    "tangled mesh: a face of this tetrahedron is shared by more than two tetrahedra",
                );
            }
        }
    }
    Ok(())
}

/// Parses whitespace-separated numbers of one line; at least `min` of them.
fn nums<T: std::str::FromStr>(
    n: usize,
    l: &str,
    min: usize,
    what: &str,
) -> Result<Vec<T>, MeshError> {
    let mut v = Vec::new();
    for tok in l.split_whitespace() {
        match tok.parse::<T>() {
            Ok(x) => v.push(x),
            Err(_) => return err(n, format!("expected {what}, found `{}`", clip(tok))),
        }
    }
    if v.len() < min {
        return err(
            n,
            format!(
                "expected {what} ({min} numbers), found {} in `{}`",
                v.len(),
                clip(l)
            ),
        );
    }
    Ok(v)
}

fn element_name(t: i64) -> &'static str {
    match t {
        1 => "2-node line",
        2 => "3-node triangle",
        3 => "4-node quadrangle",
        4 => "4-node tetrahedron",
        5 => "8-node hexahedron",
        6 => "6-node prism",
        7 => "5-node pyramid",
        8 => "3-node line",
        9 => "6-node triangle",
        11 => "10-node tetrahedron",
        15 => "1-node point",
        _ => "element",
    }
}

/// Raw mesh before node compaction: node tags, tets and tris by node tag (each with its
/// physical tag and the line, or for a binary file the byte offset, it was read at).
#[derive(Default)]
pub(crate) struct Raw {
    pub(crate) node_tags: Vec<usize>,
    pub(crate) coords: Vec<[f64; 3]>,
    pub(crate) tets: Vec<([usize; 4], i32, usize)>,
    pub(crate) tris: Vec<([usize; 3], i32, usize)>,
    pub(crate) names: Vec<(usize, i32, String)>,
    /// The edge-node tags of 10-node tetrahedra: (index into `tets`, tags in Gmsh's
    /// order of the edges 0-1, 1-2, 2-0, 0-3, 2-3, 1-3).
    pub(crate) tet_edges: Vec<(usize, [usize; 6])>,
    /// The elementary entity tag of each tetrahedron (parallel to `tets`).
    pub(crate) tet_entities: Vec<i32>,
    /// Every triangle once, with its elementary entity tag.
    pub(crate) tris_by_entity: Vec<([usize; 3], i32, usize)>,
}

/// The corners of the edges of a Gmsh 10-node tetrahedron's nodes 4..9.
const GMSH_TET10_EDGES: [[usize; 2]; 6] = [[0, 1], [1, 2], [2, 0], [0, 3], [2, 3], [1, 3]];

/// What the reader does with one element type.
#[derive(Clone, Copy)]
pub(crate) struct Kind {
    /// The number of nodes an element of the type lists.
    pub(crate) nodes: usize,
    /// 3 for a triangle, 4 for a tetrahedron (their corners are the first nodes), 0 for
    /// a skipped point or line.
    corners: usize,
}

impl Kind {
    /// Records one element with nodes `v` (node tags), the physical tags of its entity
    /// (a tetrahedron with the first tag, 0 without one; a triangle once per tag) and
    /// its elementary entity tag.
    pub(crate) fn push(self, raw: &mut Raw, v: &[usize], tags: &[i32], entity: i32, line: usize) {
        match self.corners {
            4 => {
                raw.tet_entities.push(entity);
                raw.tets.push((
                    [v[0], v[1], v[2], v[3]],
                    tags.first().copied().unwrap_or(0),
                    line,
                ));
                if self.nodes == 10 && v.len() >= 10 {
                    let mut e = [0; 6];
                    e.copy_from_slice(&v[4..10]);
                    raw.tet_edges.push((raw.tets.len() - 1, e));
                }
            }
            3 => {
                let t = [v[0], v[1], v[2]];
                raw.tris_by_entity.push((t, entity, line));
                if tags.is_empty() {
                    raw.tris.push((t, 0, line));
                }
                for &g in tags {
                    raw.tris.push((t, g, line));
                }
            }
            _ => {}
        }
    }
}

/// How the reader treats Gmsh element type `t`, or why it cannot.
pub(crate) fn element_kind(t: i64) -> Result<Kind, String> {
    let (nodes, corners) = match t {
        15 => (1, 0),
        1 => (2, 0),
        8 => (3, 0),
        2 => (3, 3),
        9 => (6, 3),
        4 => (4, 4),
        11 => (10, 4),
        t => {
            return Err(format!(
                "unsupported element type {t} ({}); only points, lines, triangles and tetrahedra of order 1 or 2 are read",
                element_name(t)
            ));
        }
    };
    Ok(Kind { nodes, corners })
}

impl Mesh {
    /// Reads a Gmsh `.msh` file (4.1 or 2.2, ASCII or binary).
    pub fn read_gmsh(path: &Path) -> Result<Mesh, MeshError> {
        let bytes = crate::io::read_bytes(path, crate::io::MAX_FILE_BYTES)
            .map_err(|message| MeshError { line: 0, message })?;
        Mesh::parse_gmsh_bytes(&bytes).map_err(|e| {
            if e.line == 0 && e.message.starts_with("not a .msh file") {
                MeshError {
                    line: 0,
                    message: format!("`{}` is {}", path.display(), e.message),
                }
            } else {
                e
            }
        })
    }

    /// Parses the bytes of a Gmsh `.msh` file: ASCII (as [`Mesh::parse_gmsh`]) or binary
    /// (file-type 1 on the format line; errors then name byte offsets instead of lines).
    pub fn parse_gmsh_bytes(bytes: &[u8]) -> Result<Mesh, MeshError> {
        // The first two lines are ASCII in both variants: `$MeshFormat`, `4.1 1 8`.
        let mut lines = bytes.splitn(3, |&b| b == b'\n');
        let first = lines.next().unwrap_or_default();
        let second = lines.next().unwrap_or_default();
        let head = std::str::from_utf8(second).unwrap_or("");
        let f: Vec<&str> = head.split_whitespace().collect();
        let binary = std::str::from_utf8(first).is_ok_and(|l| l.trim() == "$MeshFormat")
            && f.len() >= 3
            && f[1] == "1";
        if binary {
            let v4 = version_4(f[0]).or_else(|m| err(2, m))?;
            let Ok(size_t) = f[2].parse::<usize>() else {
                return err(2, format!("expected the data-size, found `{}`", clip(f[2])));
            };
            let pos = first.len() + second.len() + 2;
            let raw = crate::fem::mesh_binary::parse(bytes, pos, v4, size_t)?;
            return Mesh::from_raw(raw).map_err(|e| {
                if e.line > 0 {
                    MeshError {
                        line: 0,
                        message: format!("byte {}: {}", e.line, e.message),
                    }
                } else {
                    e
                }
            });
        }
        match std::str::from_utf8(bytes) {
            Ok(text) => Mesh::parse_gmsh(text),
            Err(e) => err(
                0,
                format!(
                    "not a .msh file: invalid UTF-8 at byte {} and no binary format line `4.1 1 8`",
                    e.valid_up_to()
                ),
            ),
        }
    }

    /// Parses the text of a Gmsh `.msh` file (4.1 or 2.2 ASCII).
    pub fn parse_gmsh(text: &str) -> Result<Mesh, MeshError> {
        let mut ls = Lines::new(text);
        ls.expect("$MeshFormat")?;
        let (n, l) = ls.next("the format line `4.1 0 8`")?;
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 3 {
            return err(
                n,
                format!(
                    "expected `version file-type data-size`, found `{}`",
                    clip(l)
                ),
            );
        }
        if f[1] != "0" {
            return err(
                n,
                format!(
                    "file-type {} in a text: a binary .msh file (file-type 1) must be read as bytes (Mesh::parse_gmsh_bytes)",
                    clip(f[1])
                ),
            );
        }
        let v4 = version_4(f[0]).or_else(|m| err(n, m))?;
        ls.expect("$EndMeshFormat")?;
        let mut raw = Raw::default();
        // Physical tags of entities (4.1): (dim, entity tag) -> physical tags.
        let mut ent_phys: HashMap<(usize, i64), Vec<i32>> = HashMap::new();
        let (mut seen_nodes, mut seen_elems) = (false, false);
        while ls.pos < ls.lines.len() {
            let (n, l) = match ls.next("a section") {
                Ok(x) => x,
                Err(_) => break,
            };
            match l {
                "$PhysicalNames" => read_names(&mut ls, &mut raw)?,
                "$Entities" if v4 => read_entities(&mut ls, &mut ent_phys)?,
                "$Nodes" => {
                    if v4 {
                        read_nodes4(&mut ls, &mut raw)?
                    } else {
                        read_nodes2(&mut ls, &mut raw)?
                    }
                    seen_nodes = true;
                }
                "$Elements" => {
                    if v4 {
                        read_elements4(&mut ls, &mut raw, &ent_phys)?
                    } else {
                        read_elements2(&mut ls, &mut raw)?
                    }
                    seen_elems = true;
                }
                "$PartitionedEntities" => {
                    return err(n, "partitioned meshes are not supported");
                }
                s if s.starts_with("$End") => {
                    return err(
                        n,
                        format!("unexpected `{}` without its section start", clip(s)),
                    );
                }
                s if s.starts_with('$') => ls.skip_section(&s[1..])?,
                s => {
                    return err(
                        n,
                        format!("expected a section start `$Name`, found `{}`", clip(s)),
                    );
                }
            }
        }
        if !seen_nodes {
            return err(0, "the file has no $Nodes section");
        }
        if !seen_elems {
            return err(0, "the file has no $Elements section");
        }
        Mesh::from_raw(raw)
    }

    fn from_raw(mut raw: Raw) -> Result<Mesh, MeshError> {
        // Without physical groups, Gmsh writes every element with tag 0 and its
        // elementary entity: the entities then name the volumes and faces.
        let entity_tags = raw.names.is_empty()
            && raw.tets.iter().all(|t| t.1 == 0)
            && raw.tris.iter().all(|t| t.1 == 0)
            && raw.tet_entities.len() == raw.tets.len()
            && raw.tet_entities.iter().any(|&e| e != 0);
        if entity_tags {
            for (t, &e) in raw.tets.iter_mut().zip(&raw.tet_entities) {
                t.1 = e;
            }
            raw.tris = std::mem::take(&mut raw.tris_by_entity);
        }
        let mut by_tag: HashMap<usize, usize> = HashMap::with_capacity(raw.node_tags.len());
        for (i, &t) in raw.node_tags.iter().enumerate() {
            by_tag.insert(t, i);
        }
        if raw.tets.is_empty() {
            return err(0, "the mesh has no tetrahedra (element type 4)");
        }
        // Keep the nodes used by tetrahedra, in file order.
        let mut used = vec![false; raw.coords.len()];
        let look = |t: usize, line: usize| -> Result<usize, MeshError> {
            by_tag.get(&t).copied().ok_or(MeshError {
                line,
                message: format!("element refers to node {t}, which is not in $Nodes"),
            })
        };
        let mut tets_i = Vec::with_capacity(raw.tets.len());
        for (t, tag, line) in &raw.tets {
            let mut e = [0; 4];
            for k in 0..4 {
                e[k] = look(t[k], *line)?;
                used[e[k]] = true;
            }
            tets_i.push((e, *tag, *line));
        }
        let mut new_index = vec![usize::MAX; raw.coords.len()];
        let mut nodes = Vec::new();
        for (i, u) in used.iter().enumerate() {
            if *u {
                new_index[i] = nodes.len();
                nodes.push(raw.coords[i]);
            }
        }
        let mut mesh = Mesh {
            nodes,
            physical_names: raw.names,
            entity_tags,
            ..Mesh::default()
        };
        // A file writes its tetrahedra with one orientation (Gmsh: positive; some 2.2
        // writers: negative); those of the other sign are inverted.
        let total = tets_i.len();
        let negative = tets_i
            .iter()
            .filter(|(e, _, _)| signed_volume(&raw.coords, e) < 0.0)
            .count();
        let (inverted_sign, minority) = if 2 * negative <= total {
            (-1.0, negative)
        } else {
            (1.0, total - negative)
        };
        let mut lines = Vec::with_capacity(total);
        for (e, tag, line) in tets_i {
            let mut t = e.map(|i| new_index[i]);
            let v = signed_volume(&mesh.nodes, &t);
            let longest = edges_of(&t)
                .iter()
                .map(|&(a, b)| {
                    let d = sub(mesh.nodes[a], mesh.nodes[b]);
                    dot(d, d).sqrt()
                })
                .fold(0.0f64, f64::max);
            if v == 0.0 || !v.is_finite() {
                return err(line, "degenerate tetrahedron (zero volume)");
            }
            if v.abs() <= MIN_SHAPE * longest.powi(3) {
                return err(
                    line,
                    format!(
                        "degenerate tetrahedron (near-zero volume {:.3e} for its longest edge {longest:.3e})",
                        v.abs()
                    ),
                );
            }
            if minority > 0 && v * inverted_sign > 0.0 {
                return err(
                    line,
                    format!(
                        "inverted tetrahedron: its orientation is opposite to that of {} of the mesh's {total} tetrahedra",
                        total - minority
                    ),
                );
            }
            if v < 0.0 {
                t.swap(1, 2);
            }
            mesh.tets.push(t);
            mesh.tet_tags.push(tag);
            lines.push(line);
        }
        check_tangles(&mesh, &lines)?;
        // Second-order edge nodes, keyed by their edge (checked to lie near it).
        let mut edge_nodes: HashMap<[usize; 2], [f64; 3]> = HashMap::new();
        for &(ti, tags) in &raw.tet_edges {
            let (e, _, line) = &raw.tets[ti];
            for (k, [a, b]) in GMSH_TET10_EDGES.iter().enumerate() {
                let m = look(tags[k], *line)?;
                let (ia, ib) = (look(e[*a], *line)?, look(e[*b], *line)?);
                let (pa, pb, pm) = (raw.coords[ia], raw.coords[ib], raw.coords[m]);
                let mid = [0, 1, 2].map(|d| 0.5 * (pa[d] + pb[d]));
                let off = sub(pm, mid);
                let len = sub(pa, pb);
                if dot(off, off) > 0.0625 * dot(len, len) {
                    return err(
                        *line,
                        format!(
                            "edge node {} of this 10-node tetrahedron is not near the middle of its edge {}-{} (Gmsh's node order expected)",
                            tags[k], e[*a], e[*b]
                        ),
                    );
                }
                let (na, nb) = (new_index[ia], new_index[ib]);
                edge_nodes.insert([na.min(nb), na.max(nb)], pm);
            }
        }
        let mut edge_nodes: Vec<([usize; 2], [f64; 3])> = edge_nodes.into_iter().collect();
        edge_nodes.sort_unstable_by_key(|(k, _)| *k);
        mesh.edge_nodes = edge_nodes;
        for (t, tag, line) in &raw.tris {
            let mut e = [0; 3];
            for k in 0..3 {
                let i = look(t[k], *line)?;
                if new_index[i] == usize::MAX {
                    return err(
                        *line,
                        format!("triangle node {} belongs to no tetrahedron", t[k]),
                    );
                }
                e[k] = new_index[i];
            }
            mesh.tris.push(e);
            mesh.tri_tags.push(*tag);
        }
        Ok(mesh)
    }

    /// A structured mesh of the box `[0, size[0]] x [0, size[1]] x [0, size[2]]` with
    /// `cells[d]` hexahedra along axis `d`, each split into six tetrahedra around its main
    /// diagonal (a conforming split). Boundary triangles are tagged 1..6 for the faces
    /// x = 0, x = Lx, y = 0, y = Ly, z = 0, z = Lz; all tetrahedra get tag 1.
    pub fn boxed(size: [f64; 3], cells: [usize; 3]) -> Result<Mesh, MeshError> {
        if cells.contains(&0) || size.iter().any(|&s| !(s > 0.0 && s.is_finite())) {
            return err(
                0,
                format!(
                    "a box needs positive sizes and cell counts, got size {size:?} and cells {cells:?}"
                ),
            );
        }
        if cells.iter().map(|&c| c as u128 + 1).product::<u128>() > 20_000_000 {
            return err(0, format!("box with {cells:?} cells is too large"));
        }
        let [nx, ny, nz] = cells;
        let id = |i: usize, j: usize, k: usize| (k * (ny + 1) + j) * (nx + 1) + i;
        let mut nodes = Vec::with_capacity((nx + 1) * (ny + 1) * (nz + 1));
        for k in 0..=nz {
            for j in 0..=ny {
                for i in 0..=nx {
                    nodes.push([
                        size[0] * i as f64 / nx as f64,
                        size[1] * j as f64 / ny as f64,
                        size[2] * k as f64 / nz as f64,
                    ]);
                }
            }
        }
        let mut tets = Vec::with_capacity(6 * nx * ny * nz);
        let perms = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    for p in &perms {
                        let mut c = [0usize; 3];
                        let mut t = [id(i, j, k); 4];
                        for s in 0..3 {
                            c[p[s]] = 1;
                            t[s + 1] = id(i + c[0], j + c[1], k + c[2]);
                        }
                        let v = signed_volume(&nodes, &t);
                        if v < 0.0 {
                            t.swap(1, 2);
                        }
                        tets.push(t);
                    }
                }
            }
        }
        let mut mesh = Mesh {
            tet_tags: vec![1; tets.len()],
            nodes,
            tets,
            ..Mesh::default()
        };
        // Boundary faces, classified by the box face they lie on.
        for (f, tet) in mesh.boundary_faces() {
            let t = mesh.tets[tet];
            let tri = [t[FACES[f][0]], t[FACES[f][1]], t[FACES[f][2]]];
            let p = tri.map(|n| mesh.nodes[n]);
            for d in 0..3 {
                for (side, val) in [(0, 0.0), (1, size[d])] {
                    if p.iter().all(|q| (q[d] - val).abs() <= 1e-12 * size[d]) {
                        mesh.tris.push(tri);
                        mesh.tri_tags.push((2 * d + side + 1) as i32);
                    }
                }
            }
        }
        mesh.physical_names = ["x0", "x1", "y0", "y1", "z0", "z1"]
            .iter()
            .enumerate()
            .map(|(i, s)| (2, i as i32 + 1, s.to_string()))
            .collect();
        Ok(mesh)
    }

    /// Faces of tetrahedra that belong to one tetrahedron only, as (local face, tet),
    /// in tetrahedron order.
    pub fn boundary_faces(&self) -> Vec<(usize, usize)> {
        let mut count: HashMap<[usize; 3], (usize, usize, usize)> = HashMap::new();
        for (e, t) in self.tets.iter().enumerate() {
            for (f, face) in FACES.iter().enumerate() {
                let mut key = [t[face[0]], t[face[1]], t[face[2]]];
                key.sort_unstable();
                count.entry(key).or_insert((0, f, e)).0 += 1;
            }
        }
        let mut out: Vec<(usize, usize)> = count
            .values()
            .filter(|(c, _, _)| *c == 1)
            .map(|&(_, f, e)| (f, e))
            .collect();
        out.sort_unstable_by_key(|&(f, e)| (e, f));
        out
    }

    /// Names of the physical groups, for messages: "507 (left_chamber), 509 (...)".
    pub fn group_list(&self, dim: usize) -> String {
        let mut tags: Vec<i32> = if dim == 2 {
            self.tri_tags.clone()
        } else {
            self.tet_tags.clone()
        };
        tags.sort_unstable();
        tags.dedup();
        if self.entity_tags {
            let what = if dim == 2 { "surfaces" } else { "volumes" };
            let list: Vec<String> = tags.iter().map(i32::to_string).collect();
            return format!(
                "{} (the file defines no physical groups: these are the tags of its {what})",
                list.join(", ")
            );
        }
        if tags.iter().all(|&t| t == 0) {
            let kind = if dim == 2 { "Surface" } else { "Volume" };
            return format!(
                "none: no physical {} group is defined (in Gmsh, name the faces with `Physical {kind}`; elements outside every group get tag 0)",
                if dim == 2 { "surface" } else { "volume" }
            );
        }
        tags.iter()
            .map(|t| {
                match self
                    .physical_names
                    .iter()
                    .find(|(d, g, _)| *d == dim && g == t)
                {
                    Some((_, _, name)) => format!("{t} ({name})"),
                    None => t.to_string(),
                }
            })
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Axis-aligned bounding box: (min, max).
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &self.nodes {
            for d in 0..3 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        (lo, hi)
    }
}

/// Local node indices of the four faces of a tetrahedron, each oriented so that its
/// right-hand normal points out of a positively oriented tetrahedron.
pub const FACES: [[usize; 3]; 4] = [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]];

/// Six times the signed volume of a tetrahedron.
pub fn signed_volume(nodes: &[[f64; 3]], t: &[usize; 4]) -> f64 {
    let p = t.map(|i| nodes[i]);
    let a = sub(p[1], p[0]);
    let b = sub(p[2], p[0]);
    let c = sub(p[3], p[0]);
    dot(a, cross(b, c))
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// One line `dim tag "name"` of `$PhysicalNames`.
pub(crate) fn physical_name(l: &str) -> Result<(usize, i32, String), String> {
    let mut it = l.splitn(3, char::is_whitespace);
    let dim = it.next().and_then(|s| s.parse::<usize>().ok());
    let tag = it.next().and_then(|s| s.trim().parse::<i32>().ok());
    let name = it.next().map(|s| s.trim().trim_matches('"').to_string());
    match (dim, tag, name) {
        (Some(d), Some(t), Some(s)) => Ok((d, t, s)),
        _ => Err(format!(
            "expected a physical name `dim tag \"name\"`, found `{}`",
            clip(l)
        )),
    }
}

/// Whether a format line's version is 4.1 (true) or 2.x (false), or why it is neither.
fn version_4(v: &str) -> Result<bool, String> {
    match v {
        "4.1" => Ok(true),
        "2.2" | "2.1" | "2" => Ok(false),
        v => Err(format!(
            "unsupported .msh version {} (supported: 4.1 and 2.2)",
            clip(v)
        )),
    }
}

fn read_names(ls: &mut Lines<'_>, raw: &mut Raw) -> Result<(), MeshError> {
    let (n, l) = ls.next("the number of physical names")?;
    let count = nums::<usize>(n, l, 1, "the number of physical names")?[0];
    for _ in 0..count {
        let (n, l) = ls.next("a physical name `dim tag \"name\"`")?;
        raw.names.push(physical_name(l).or_else(|m| err(n, m))?);
    }
    ls.expect("$EndPhysicalNames")
}

fn read_entities(
    ls: &mut Lines<'_>,
    phys: &mut HashMap<(usize, i64), Vec<i32>>,
) -> Result<(), MeshError> {
    let (n, l) = ls.next("entity counts")?;
    let c = nums::<usize>(n, l, 4, "entity counts `points curves surfaces volumes`")?;
    for dim in 0..4 {
        for _ in 0..c[dim] {
            let (n, l) = ls.next("an entity")?;
            let v = nums::<f64>(n, l, if dim == 0 { 5 } else { 8 }, "an entity")?;
            let at = if dim == 0 { 4 } else { 7 };
            let np = v[at];
            if !(np >= 0.0 && np.fract() == 0.0 && np <= (v.len() - at - 1) as f64) {
                let shown = if np.fract() == 0.0 && np.abs() < 1e15 {
                    format!("{}", np as i64)
                } else {
                    format!("{np:e}")
                };
                return err(
                    n,
                    format!(
                        "entity lists {shown} physical tags but has {}",
                        v.len() - at - 1
                    ),
                );
            }
            let np = np as usize;
            let tags = v[at + 1..at + 1 + np].iter().map(|&t| t as i32).collect();
            phys.insert((dim, v[0] as i64), tags);
        }
    }
    ls.expect("$EndEntities")
}

fn read_nodes4(ls: &mut Lines<'_>, raw: &mut Raw) -> Result<(), MeshError> {
    let (n, l) = ls.next("node counts")?;
    let h = nums::<usize>(n, l, 4, "`numEntityBlocks numNodes minNodeTag maxNodeTag`")?;
    let (blocks, total) = (h[0], h[1]);
    for _ in 0..blocks {
        let (n, l) = ls.next("a node block header")?;
        let b = nums::<usize>(n, l, 4, "a node block header `dim tag parametric count`")?;
        let (parametric, count) = (b[2], b[3]);
        if parametric != 0 {
            return err(n, "parametric node coordinates are not supported");
        }
        let start = raw.node_tags.len();
        for _ in 0..count {
            let (n, l) = ls.next("a node tag")?;
            raw.node_tags.push(nums::<usize>(n, l, 1, "a node tag")?[0]);
        }
        for k in 0..count {
            let (n, l) = ls.next("node coordinates `x y z`")?;
            let x = nums::<f64>(n, l, 3, "node coordinates `x y z`")?;
            if let Some(why) = bad_coordinates(&x) {
                return err(n, format!("node {} has {why}", raw.node_tags[start + k]));
            }
            raw.coords.push([x[0], x[1], x[2]]);
        }
    }
    if raw.node_tags.len() != total {
        let (n, _) = (ls.pos, ());
        return err(
            n,
            format!(
                "the header announces {total} nodes but the blocks hold {}",
                raw.node_tags.len()
            ),
        );
    }
    ls.expect("$EndNodes")
}

fn read_elements4(
    ls: &mut Lines<'_>,
    raw: &mut Raw,
    phys: &HashMap<(usize, i64), Vec<i32>>,
) -> Result<(), MeshError> {
    let (n, l) = ls.next("element counts")?;
    let h = nums::<usize>(n, l, 4, "`numEntityBlocks numElements minTag maxTag`")?;
    let (blocks, total) = (h[0], h[1]);
    let mut seen = 0;
    for _ in 0..blocks {
        let (n, l) = ls.next("an element block header")?;
        let b = nums::<i64>(n, l, 4, "an element block header `dim tag type count`")?;
        let (dim, etag, ty, count) = (b[0] as usize, b[1], b[2], b[3].max(0) as usize);
        let tags = phys.get(&(dim, etag)).cloned().unwrap_or_default();
        let kind = element_kind(ty).or_else(|m| err(n, m))?;
        for _ in 0..count {
            let (n, l) = ls.next("an element `tag node...`")?;
            let v = nums::<usize>(n, l, kind.nodes + 1, "an element `tag node...`")?;
            kind.push(raw, &v[1..], &tags, etag as i32, n);
        }
        seen += count;
    }
    if seen != total {
        return err(
            ls.pos,
            format!("the header announces {total} elements but the blocks hold {seen}"),
        );
    }
    ls.expect("$EndElements")
}

fn read_nodes2(ls: &mut Lines<'_>, raw: &mut Raw) -> Result<(), MeshError> {
    let (n, l) = ls.next("the number of nodes")?;
    let count = nums::<usize>(n, l, 1, "the number of nodes")?[0];
    for _ in 0..count {
        let (n, l) = ls.next("a node `tag x y z`")?;
        let v = nums::<f64>(n, l, 4, "a node `tag x y z`")?;
        if let Some(why) = bad_coordinates(&v[1..4]) {
            return err(n, format!("node {} has {why}", v[0]));
        }
        if v[0] < 0.0 || v[0].fract() != 0.0 {
            return err(n, format!("expected a node tag, found {}", v[0]));
        }
        raw.node_tags.push(v[0] as usize);
        raw.coords.push([v[1], v[2], v[3]]);
    }
    ls.expect("$EndNodes")
}

fn read_elements2(ls: &mut Lines<'_>, raw: &mut Raw) -> Result<(), MeshError> {
    let (n, l) = ls.next("the number of elements")?;
    let count = nums::<usize>(n, l, 1, "the number of elements")?[0];
    for _ in 0..count {
        let (n, l) = ls.next("an element `tag type ntags tags... nodes...`")?;
        let v = nums::<i64>(n, l, 3, "an element `tag type ntags tags... nodes...`")?;
        let (ty, ntags) = (v[1], v[2].max(0) as usize);
        let kind = element_kind(ty).or_else(|m| err(n, m))?;
        let nn = kind.nodes;
        if ntags > v.len() || v.len() < 3 + ntags + nn {
            return err(
                n,
                format!(
                    "expected {} numbers for a {}, found {}",
                    3 + ntags + nn,
                    element_name(ty),
                    v.len()
                ),
            );
        }
        let phys = if ntags > 0 { v[3] as i32 } else { 0 };
        let entity = if ntags > 1 { v[4] as i32 } else { 0 };
        let nodes: Vec<usize> = v[3 + ntags..3 + ntags + nn]
            .iter()
            .map(|&x| x.max(0) as usize)
            .collect();
        kind.push(raw, &nodes, &[phys], entity, n);
    }
    ls.expect("$EndElements")
}
