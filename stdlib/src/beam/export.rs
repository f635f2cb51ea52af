//! Text exports of beam results (Rust API; the caller writes the files): node histories
//! as CSV or JSON, and the deformed center-line over a period as point lists in the x-z
//! plane (the robot's plane of bending) for the plot `eel::plot::centerline`.
//!
//! A history is a `[steps, n, 6]` tensor (`beam.periodic`'s outputs): per time sample and
//! node the DOFs `[u_x, u_y, u_z, θ_x, θ_y, θ_z]`.

use super::{BeamError, BeamResult};
use eel_runtime::Tensor;
use std::fmt::Write;

/// DOF names of a history's last axis.
pub const DOF_NAMES: [&str; 6] = ["ux", "uy", "uz", "rx", "ry", "rz"];

fn dims(h: &Tensor) -> BeamResult<(usize, usize)> {
    match h.dims() {
        [s, n, 6] => Ok((*s, *n)),
        d => Err(BeamError::invalid(format!(
            "a history must have shape [steps, n, 6], got {d:?}"
        ))),
    }
}

/// CSV with the header `step,time,node,ux,uy,uz,rx,ry,rz`, one row per sample and node;
/// `dt` is the sample spacing.
pub fn history_csv(h: &Tensor, dt: f64) -> BeamResult<String> {
    let (s, n) = dims(h)?;
    let mut out = String::from("step,time,node,ux,uy,uz,rx,ry,rz\n");
    for k in 0..s {
        for i in 0..n {
            let row = &h.data()[(k * n + i) * 6..(k * n + i) * 6 + 6];
            let _ = write!(out, "{k},{:e},{i}", k as f64 * dt);
            for v in row {
                let _ = write!(out, ",{v:e}");
            }
            out.push('\n');
        }
    }
    Ok(out)
}

/// JSON `{"dt": .., "steps": .., "nodes": .., "dofs": [..], "data": [step][node][dof]}`.
pub fn history_json(h: &Tensor, dt: f64) -> BeamResult<String> {
    let (s, n) = dims(h)?;
    let data: Vec<Vec<Vec<f64>>> = (0..s)
        .map(|k| {
            (0..n)
                .map(|i| h.data()[(k * n + i) * 6..(k * n + i) * 6 + 6].to_vec())
                .collect()
        })
        .collect();
    let v =
        serde_json::json!({ "dt": dt, "steps": s, "nodes": n, "dofs": DOF_NAMES, "data": data });
    serde_json::to_string(&v).map_err(|e| BeamError::invalid(e.to_string()))
}

/// A center-line in the x-z plane: `(x, z)` points, one per node.
pub type Line = Vec<(f64, f64)>;

/// The center-line in the x-z plane: the undeformed line `X` of `nodes [n, 3]` and the
/// deformed one `X + scale u` at every sample of the history `h [steps, n, 6]`, as
/// `(x, z)` points (for `eel::plot::centerline`).
pub fn centerline_xz(nodes: &Tensor, h: &Tensor, scale: f64) -> BeamResult<(Line, Vec<Line>)> {
    let (s, n) = dims(h)?;
    if nodes.dims() != [n, 3] {
        return Err(BeamError::invalid(format!(
            "nodes must have shape [{n}, 3], got {:?}",
            nodes.dims()
        )));
    }
    let x = |i: usize| nodes.data()[3 * i];
    let z = |i: usize| nodes.data()[3 * i + 2];
    let deformed = (0..s)
        .map(|k| {
            (0..n)
                .map(|i| {
                    (
                        x(i) + scale * h.data()[(k * n + i) * 6],
                        z(i) + scale * h.data()[(k * n + i) * 6 + 2],
                    )
                })
                .collect()
        })
        .collect();
    Ok(((0..n).map(|i| (x(i), z(i))).collect(), deformed))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exports_have_one_entry_per_sample_and_node() {
        let h = Tensor::from_fn([3, 2, 6], |i| i as f64 * 0.01);
        let csv = history_csv(&h, 0.1).unwrap();
        assert_eq!(csv.lines().count(), 1 + 6);
        assert!(csv.lines().nth(2).unwrap().starts_with("0,0e0,1,"), "{csv}");
        let j: serde_json::Value = serde_json::from_str(&history_json(&h, 0.1).unwrap()).unwrap();
        assert_eq!(j["data"][2][1][5].as_f64().unwrap(), h.data()[35]);
        let nodes = Tensor::new([2, 3], vec![0.0, 0.0, 0.0, -1.0, 0.0, 0.0]).unwrap();
        let (base, lines) = centerline_xz(&nodes, &h, 2.0).unwrap();
        assert_eq!(base, vec![(0.0, 0.0), (-1.0, 0.0)]);
        assert_eq!(lines.len(), 3);
        // Sample 2, node 1: x = -1 + 2 u_x, z = 0 + 2 u_z.
        let u = |d: usize| h.data()[(2 * 2 + 1) * 6 + d];
        assert_eq!(lines[2][1], (-1.0 + 2.0 * u(0), 2.0 * u(2)));
        assert!(centerline_xz(&Tensor::zeros([3, 3]), &h, 1.0).is_err());
        assert!(
            history_csv(&Tensor::zeros([3, 2]), 0.1)
                .unwrap_err()
                .message()
                .contains("[steps, n, 6]")
        );
    }
}
