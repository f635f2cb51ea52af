//! Legacy ASCII VTK export of the body (cell data σ, μ, Cp) and of the wake (cell data
//! μ) of each time step, for ParaView.

use super::solver::Solution;
use std::fmt::Write as _;

/// Writes `{prefix}_body_{n:04}.vtk` and (if it has panels) `{prefix}_wake_{n:04}.vtk`
/// for every step of `sol` (which must have been computed with `keep`).
pub fn write(
    prefix: &str,
    ni: usize,
    nj: usize,
    nodes: &[f64],
    sol: &Solution,
) -> super::PanelResult<()> {
    let stride = (ni + 1) * nj * 3;
    for n in 0..sol.mu.len() {
        let x = &nodes[n * stride..(n + 1) * stride];
        let pts: Vec<[f64; 3]> = x.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let mut quads = Vec::new();
        for i in 0..ni {
            for j in 0..nj - 1 {
                let id = |i: usize, j: usize| i * nj + j;
                quads.push([id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        let fields: Vec<(&str, &[f64])> = vec![
            ("sigma", sol.sigma.get(n).map_or(&[][..], |v| v.as_slice())),
            ("mu", sol.mu[n].as_slice()),
            ("cp", sol.cp.get(n).map_or(&[][..], |v| v.as_slice())),
        ];
        let text = grid(&format!("eel panel body, step {n}"), &pts, &quads, &fields);
        let path = format!("{prefix}_body_{n:04}.vtk");
        std::fs::write(&path, text)
            .map_err(|e| crate::error::PhysicsError::io(format!("cannot write {path}: {e}")))?;
        if let Some((lines, strengths)) = sol.wake.get(n) {
            if lines.len() < 2 {
                continue;
            }
            let m = lines[0].len();
            let pts: Vec<[f64; 3]> = lines.iter().flatten().copied().collect();
            let mut quads = Vec::new();
            let mut mu = Vec::new();
            for k in 0..lines.len() - 1 {
                for j in 0..m - 1 {
                    let id = |k: usize, j: usize| k * m + j;
                    quads.push([id(k, j), id(k + 1, j), id(k + 1, j + 1), id(k, j + 1)]);
                    mu.push(strengths[k][j]);
                }
            }
            let text = grid(
                &format!("eel panel wake, step {n}"),
                &pts,
                &quads,
                &[("mu", &mu)],
            );
            let path = format!("{prefix}_wake_{n:04}.vtk");
            std::fs::write(&path, text)
                .map_err(|e| crate::error::PhysicsError::io(format!("cannot write {path}: {e}")))?;
        }
    }
    Ok(())
}

fn grid(title: &str, pts: &[[f64; 3]], quads: &[[usize; 4]], fields: &[(&str, &[f64])]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# vtk DataFile Version 3.0\n{title}\nASCII\nDATASET POLYDATA"
    );
    let _ = writeln!(s, "POINTS {} double", pts.len());
    for p in pts {
        let _ = writeln!(s, "{:e} {:e} {:e}", p[0], p[1], p[2]);
    }
    let _ = writeln!(s, "POLYGONS {} {}", quads.len(), quads.len() * 5);
    for q in quads {
        let _ = writeln!(s, "4 {} {} {} {}", q[0], q[1], q[2], q[3]);
    }
    let _ = writeln!(s, "CELL_DATA {}", quads.len());
    for (name, v) in fields {
        if v.len() != quads.len() {
            continue;
        }
        let _ = writeln!(s, "SCALARS {name} double 1\nLOOKUP_TABLE default");
        for x in *v {
            let _ = writeln!(s, "{x:e}");
        }
    }
    s
}
