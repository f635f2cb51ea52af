//! Text exports of beam results (Rust API; the caller writes the files): node histories
//! as CSV or JSON, and the deformed center-line over a period as an SVG (the x-z plane,
//! the robot's plane of bending).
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

/// An SVG of the center-line in the x-z plane: the undeformed line (gray) and the
/// deformed one `X + scale u` at every sample (colored by time), `nodes [n, 3]`.
pub fn centerline_svg(nodes: &Tensor, h: &Tensor, scale: f64) -> BeamResult<String> {
    let (s, n) = dims(h)?;
    if nodes.dims() != [n, 3] {
        return Err(BeamError::invalid(format!(
            "nodes must have shape [{n}, 3], got {:?}",
            nodes.dims()
        )));
    }
    let x = |i: usize| nodes.data()[3 * i];
    let z = |i: usize| nodes.data()[3 * i + 2];
    let lines: Vec<Vec<(f64, f64)>> = (0..s)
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
    let all = lines
        .iter()
        .flatten()
        .copied()
        .chain((0..n).map(|i| (x(i), z(i))));
    let (mut x0, mut x1, mut z0, mut z1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (a, b) in all {
        x0 = x0.min(a);
        x1 = x1.max(a);
        z0 = z0.min(b);
        z1 = z1.max(b);
    }
    if !(x0.is_finite() && x1.is_finite() && z0.is_finite() && z1.is_finite()) {
        return Err(BeamError::invalid(
            "the center-line has non-finite coordinates",
        ));
    }
    let (w, hgt, pad) = (800.0, 400.0, 20.0);
    // Equal scales on both axes (exaggerate deflections with `scale`).
    let f = ((w - 2.0 * pad) / (x1 - x0).max(1e-12)).min((hgt - 2.0 * pad) / (z1 - z0).max(1e-12));
    let px = |a: f64| pad + (x1 - a) * f; // head (+x) on the left
    let pz = |b: f64| hgt / 2.0 - (b - 0.5 * (z0 + z1)) * f;
    let mut out = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{hgt}\" viewBox=\"0 0 {w} {hgt}\">\n"
    );
    let poly = |pts: &[(f64, f64)], style: &str| -> String {
        let p: Vec<String> = pts
            .iter()
            .map(|&(a, b)| format!("{:.2},{:.2}", px(a), pz(b)))
            .collect();
        format!(
            "<polyline fill=\"none\" {style} points=\"{}\"/>\n",
            p.join(" ")
        )
    };
    let base: Vec<(f64, f64)> = (0..n).map(|i| (x(i), z(i))).collect();
    out += &poly(&base, "stroke=\"#999\" stroke-dasharray=\"4 3\"");
    for (k, l) in lines.iter().enumerate() {
        let hue = 360.0 * k as f64 / s as f64;
        out += &poly(
            l,
            &format!("stroke=\"hsl({hue:.0},70%,45%)\" stroke-width=\"1.5\""),
        );
    }
    out += "</svg>\n";
    Ok(out)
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
        let svg = centerline_svg(&nodes, &h, 1.0).unwrap();
        assert_eq!(svg.matches("<polyline").count(), 4);
        assert!(
            history_csv(&Tensor::zeros([3, 2]), 0.1)
                .unwrap_err()
                .message()
                .contains("[steps, n, 6]")
        );
    }
}
