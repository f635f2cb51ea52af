//! Output for inspection: legacy ASCII VTK files (ParaView, VisIt) of volumes, FFD blocks,
//! panel meshes, beam lines and section grids, and the cross-section outlines that
//! `eel::plot::sections` overlays (a baseline against designs, like the paper's Fig. 7).
//! The writers return the file contents; writing them is the caller's business.
//!
//! VTK layouts: a volume or block is a `STRUCTURED_GRID` whose points are the control
//! points in their row-major order (`DIMENSIONS n_w n_v n_u`: VTK's first index runs
//! fastest, which is the last parametric index here). A quad grid `[na + 1][nb + 1]` is
//! `POLYDATA` with one `POLYGONS` cell per quad, vertices `(a, b), (a, b + 1),
//! (a + 1, b + 1), (a + 1, b)`, so VTK's right-hand normal is the panel mesh's outward
//! normal. A line of points is `POLYDATA` with one `LINES` cell.

use super::bspline::BSpline;
use std::fmt::Write;

fn header(out: &mut String, title: &str, kind: &str) {
    let title: String = title.chars().filter(|c| *c != '\n').take(250).collect();
    let _ = write!(
        out,
        "# vtk DataFile Version 3.0\n{title}\nASCII\nDATASET {kind}\n"
    );
}

fn points(out: &mut String, pts: &[f64]) {
    let _ = writeln!(out, "POINTS {} double", pts.len() / 3);
    for p in pts.chunks_exact(3) {
        let _ = writeln!(out, "{:e} {:e} {:e}", p[0], p[1], p[2]);
    }
}

/// A structured grid of `dims = [n_0, n_1, n_2]` points stored row-major (last index
/// fastest), such as a volume's control points.
pub fn vtk_structured_grid(title: &str, dims: [usize; 3], pts: &[f64]) -> String {
    assert_eq!(pts.len(), 3 * dims[0] * dims[1] * dims[2]);
    let mut out = String::new();
    header(&mut out, title, "STRUCTURED_GRID");
    let _ = writeln!(out, "DIMENSIONS {} {} {}", dims[2], dims[1], dims[0]);
    points(&mut out, pts);
    out
}

/// The control points of a volume (or FFD block) as a structured grid.
pub fn vtk_control_grid(title: &str, v: &BSpline) -> String {
    let c = v.counts();
    vtk_structured_grid(title, [c[0], c[1], c[2]], v.control_points())
}

/// Quads of a structured grid of `[na + 1][nb + 1]` nodes (row-major, three coordinates).
pub fn vtk_quads(title: &str, na: usize, nb: usize, nodes: &[f64]) -> String {
    assert_eq!(nodes.len(), 3 * (na + 1) * (nb + 1));
    let mut out = String::new();
    header(&mut out, title, "POLYDATA");
    points(&mut out, nodes);
    quads(&mut out, 0, na, nb, true);
    out
}

fn quads(out: &mut String, offset: usize, na: usize, nb: usize, head: bool) {
    let id = |a: usize, b: usize| offset + a * (nb + 1) + b;
    if head {
        let _ = writeln!(out, "POLYGONS {} {}", na * nb, 5 * na * nb);
    }
    for a in 0..na {
        for b in 0..nb {
            let _ = writeln!(
                out,
                "4 {} {} {} {}",
                id(a, b),
                id(a, b + 1),
                id(a + 1, b + 1),
                id(a + 1, b)
            );
        }
    }
}

/// A polyline through `pts` (such as the beam's center line).
pub fn vtk_polyline(title: &str, pts: &[f64]) -> String {
    let n = pts.len() / 3;
    let mut out = String::new();
    header(&mut out, title, "POLYDATA");
    points(&mut out, pts);
    let _ = writeln!(out, "LINES 1 {}", n + 1);
    let ids: Vec<String> = (0..n).map(|i| i.to_string()).collect();
    let _ = writeln!(out, "{n} {}", ids.join(" "));
    out
}

/// Several quad grids in one file (such as the cross-section grids of every station):
/// `grids` lists `(na, nb, nodes)`.
pub fn vtk_quad_grids(title: &str, grids: &[(usize, usize, &[f64])]) -> String {
    let mut out = String::new();
    header(&mut out, title, "POLYDATA");
    let all: Vec<f64> = grids.iter().flat_map(|g| g.2.iter().copied()).collect();
    points(&mut out, &all);
    let cells: usize = grids.iter().map(|g| g.0 * g.1).sum();
    let _ = writeln!(out, "POLYGONS {cells} {}", 5 * cells);
    let mut offset = 0;
    for &(na, nb, nodes) in grids {
        quads(&mut out, offset, na, nb, false);
        offset += nodes.len() / 3;
    }
    out
}

/// The outer surface of a volume (its six boundary faces), each sampled on a grid of
/// `n` intervals per parametric direction, as quads.
pub fn vtk_volume_surface(title: &str, v: &BSpline, n: [usize; 3]) -> String {
    let mut faces: Vec<(usize, usize, Vec<f64>)> = Vec::new();
    // (fixed direction, value, the two running directions)
    for (fixed, a, b) in [(0, 1, 2), (1, 0, 2), (2, 0, 1)] {
        for side in [0.0, 1.0] {
            let mut nodes = Vec::with_capacity(3 * (n[a] + 1) * (n[b] + 1));
            for i in 0..=n[a] {
                for j in 0..=n[b] {
                    let mut t = [0.0; 3];
                    t[fixed] = side;
                    t[a] = i as f64 / n[a] as f64;
                    t[b] = j as f64 / n[b] as f64;
                    nodes.extend(v.evaluate(&t));
                }
            }
            faces.push((n[a], n[b], nodes));
        }
    }
    let grids: Vec<(usize, usize, &[f64])> =
        faces.iter().map(|f| (f.0, f.1, f.2.as_slice())).collect();
    vtk_quad_grids(title, &grids)
}

/// One cross-section outline, for the overlay `eel::plot::sections`.
#[derive(Clone, Debug, PartialEq)]
pub struct Outline {
    /// Legend text.
    pub label: String,
    /// The line's colour, RGB (`[0x88, 0x88, 0x88]` is grey).
    pub color: [u8; 3],
    /// The closed outline as `(z, y)` points (width, height), metres.
    pub points: Vec<[f64; 2]>,
}

/// The boundary of one section grid `[nv + 1][nw + 1]` (the layout of
/// `geometry.sections`) as a closed loop of `(z, y)` points: bottom edge (`v = 0`, `w`
/// increasing), the `w = 1` side upward, the top edge back and the `w = 0` side down.
pub fn section_outline(grid: &[f64], nv: usize, nw: usize) -> Vec<[f64; 2]> {
    let at = |i: usize, k: usize| {
        let p = &grid[3 * (i * (nw + 1) + k)..3 * (i * (nw + 1) + k) + 3];
        [p[2], p[1]]
    };
    let mut out = Vec::with_capacity(2 * (nv + nw));
    for k in 0..nw {
        out.push(at(0, k));
    }
    for i in 0..nv {
        out.push(at(i, nw));
    }
    for k in (1..=nw).rev() {
        out.push(at(nv, k));
    }
    for i in (1..=nv).rev() {
        out.push(at(i, 0));
    }
    out
}

/// What [`parse_vtk`] found in a legacy ASCII VTK file.
#[derive(Clone, Debug, PartialEq)]
pub struct VtkSummary {
    /// The dataset kind (`STRUCTURED_GRID`, `POLYDATA`).
    pub kind: String,
    /// The points.
    pub points: Vec<[f64; 3]>,
    /// The cells (polygons and lines) as point indices.
    pub cells: Vec<Vec<usize>>,
}

/// Reads back a legacy ASCII VTK file of the kinds written here, checking its header, the
/// point count against `DIMENSIONS`, the cell sizes and every point index.
pub fn parse_vtk(text: &str) -> Result<VtkSummary, String> {
    let mut lines = text.lines();
    if lines.next() != Some("# vtk DataFile Version 3.0") {
        return Err("not a legacy VTK file (version line)".into());
    }
    lines.next().ok_or("no title line")?;
    if lines.next() != Some("ASCII") {
        return Err("not an ASCII VTK file".into());
    }
    let kind = lines
        .next()
        .and_then(|l| l.strip_prefix("DATASET "))
        .ok_or("no DATASET line")?
        .to_string();
    let num = |x: &str| {
        x.parse::<f64>()
            .map_err(|e| format!("bad number `{x}`: {e}"))
    };
    let int = |x: &str| {
        x.parse::<usize>()
            .map_err(|e| format!("bad integer `{x}`: {e}"))
    };
    let mut points = Vec::new();
    let mut cells = Vec::new();
    let mut dims = None;
    while let Some(l) = lines.next() {
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.first().copied() {
            Some("DIMENSIONS") if w.len() == 4 => {
                let mut n = 1;
                for x in &w[1..] {
                    n *= int(x)?;
                }
                dims = Some(n);
            }
            Some("POINTS") if w.len() == 3 => {
                for _ in 0..int(w[1])? {
                    let c = lines.next().ok_or("missing points")?;
                    let c: Vec<f64> = c.split_whitespace().map(num).collect::<Result<_, _>>()?;
                    if c.len() != 3 {
                        return Err(format!("a point with {} coordinates", c.len()));
                    }
                    points.push([c[0], c[1], c[2]]);
                }
            }
            Some("POLYGONS" | "LINES") if w.len() == 3 => {
                let (n, size) = (int(w[1])?, int(w[2])?);
                let mut total = 0;
                for _ in 0..n {
                    let c = lines.next().ok_or("missing cells")?;
                    let c: Vec<usize> = c.split_whitespace().map(int).collect::<Result<_, _>>()?;
                    if c.is_empty() || c[0] + 1 != c.len() {
                        return Err("a cell whose size does not match its indices".into());
                    }
                    total += c.len();
                    cells.push(c[1..].to_vec());
                }
                if total != size {
                    return Err(format!("cell list size {size}, counted {total}"));
                }
            }
            None => {}
            Some(_) => return Err(format!("unexpected line `{l}`")),
        }
    }
    if dims.is_some_and(|d| d != points.len()) {
        return Err(format!(
            "DIMENSIONS give {dims:?} points, {} listed",
            points.len()
        ));
    }
    if cells.iter().flatten().any(|&i| i >= points.len()) {
        return Err("a cell refers to a missing point".into());
    }
    Ok(VtkSummary {
        kind,
        points,
        cells,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::bspline::Basis;

    #[test]
    fn vtk_files_parse_back() {
        let v = BSpline::volume(
            Basis::uniform(1, 2).unwrap(),
            Basis::uniform(2, 3).unwrap(),
            Basis::uniform(1, 2).unwrap(),
            3,
            (0..36).map(|i| i as f64 * 0.1).collect(),
        )
        .unwrap();
        let parse = |t: &str| {
            let s = parse_vtk(t).unwrap();
            (s.points, s.cells)
        };
        let (p, c) = parse(&vtk_control_grid("block", &v));
        assert_eq!((p.len(), c.len()), (12, 0));
        assert_eq!(p[5], [15.0 * 0.1, 16.0 * 0.1, 17.0 * 0.1]);
        let (p, c) = parse(&vtk_volume_surface("surface", &v, [2, 3, 4]));
        assert_eq!(c.len(), 2 * (3 * 4 + 2 * 4 + 2 * 3));
        assert_eq!(p.len(), 2 * (4 * 5 + 3 * 5 + 3 * 4));
        let (p, c) = parse(&vtk_polyline(
            "line",
            &[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0],
        ));
        assert_eq!((p.len(), c), (3, vec![vec![0, 1, 2]]));
        assert!(
            parse_vtk(
                "# vtk DataFile Version 3.0\nx\nASCII\nDATASET POLYDATA\nPOINTS 2 double\n0 0 0\n"
            )
            .is_err()
        );
    }
}
