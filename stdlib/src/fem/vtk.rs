//! Legacy ASCII VTK export (`.vtk`, an unstructured grid readable by ParaView) of a
//! deformed tetrahedral mesh: points at `X + u`, the displacement as point vectors, and
//! per cell the Cauchy stress tensor, its von Mises value, the strain energy density and
//! the material index.

use std::fmt::Write as _;
use std::path::Path;

/// `base` with `_k` before its extension (`out.vtk` -> `out_3.vtk`).
pub fn numbered(base: &str, k: usize) -> String {
    match base.rfind('.') {
        Some(i) if !base[i..].contains('/') => format!("{}_{k}{}", &base[..i], &base[i..]),
        _ => format!("{base}_{k}"),
    }
}

/// Von Mises stress of a row-major 3x3 Cauchy stress.
pub fn von_mises(s: &[f64; 9]) -> f64 {
    let (a, b, c) = (s[0], s[4], s[8]);
    let (xy, yz, zx) = (s[1], s[5], s[2]);
    (0.5 * ((a - b).powi(2) + (b - c).powi(2) + (c - a).powi(2))
        + 3.0 * (xy * xy + yz * yz + zx * zx))
        .sqrt()
}

/// The file text.
pub fn render(
    tets: &[[usize; 4]],
    x: &[f64],
    u: &[f64],
    cells: &[([f64; 9], f64)],
    material: &[usize],
) -> String {
    let n = x.len() / 3;
    let mut s = String::with_capacity(64 * (n + 2 * tets.len()));
    s.push_str("# vtk DataFile Version 3.0\neel fem.solve: deformed mesh\nASCII\nDATASET UNSTRUCTURED_GRID\n");
    let _ = writeln!(s, "POINTS {n} double");
    for i in 0..n {
        let _ = writeln!(
            s,
            "{:e} {:e} {:e}",
            x[3 * i] + u[3 * i],
            x[3 * i + 1] + u[3 * i + 1],
            x[3 * i + 2] + u[3 * i + 2]
        );
    }
    let _ = writeln!(s, "CELLS {} {}", tets.len(), 5 * tets.len());
    for t in tets {
        let _ = writeln!(s, "4 {} {} {} {}", t[0], t[1], t[2], t[3]);
    }
    let _ = writeln!(s, "CELL_TYPES {}", tets.len());
    for _ in tets {
        s.push_str("10\n");
    }
    let _ = writeln!(s, "POINT_DATA {n}\nVECTORS displacement double");
    for i in 0..n {
        let _ = writeln!(s, "{:e} {:e} {:e}", u[3 * i], u[3 * i + 1], u[3 * i + 2]);
    }
    let _ = writeln!(s, "CELL_DATA {}\nTENSORS cauchy_stress double", tets.len());
    for (c, _) in cells {
        for r in 0..3 {
            let _ = writeln!(s, "{:e} {:e} {:e}", c[3 * r], c[3 * r + 1], c[3 * r + 2]);
        }
    }
    s.push_str("SCALARS von_mises double 1\nLOOKUP_TABLE default\n");
    for (c, _) in cells {
        let _ = writeln!(s, "{:e}", von_mises(c));
    }
    s.push_str("SCALARS energy_density double 1\nLOOKUP_TABLE default\n");
    for (_, e) in cells {
        let _ = writeln!(s, "{e:e}");
    }
    s.push_str("SCALARS material int 1\nLOOKUP_TABLE default\n");
    for m in material {
        let _ = writeln!(s, "{m}");
    }
    s
}

/// Writes the deformed mesh to `path`.
pub fn write(
    path: &Path,
    tets: &[[usize; 4]],
    x: &[f64],
    u: &[f64],
    cells: &[([f64; 9], f64)],
    material: &[usize],
) -> std::io::Result<()> {
    std::fs::write(path, render(tets, x, u, cells, material))
}
