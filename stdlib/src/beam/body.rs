//! `beam.body_displacements`: the displacement of arbitrary body points (a wire-frame of
//! the body) from the beam's node histories, an affine map of the beam states.
//!
//! Each point `X` is projected once onto the undeformed center-line polyline (the chain
//! `0-1-2-...` of the nodes): on its nearest segment `a-b`,
//! `s = clamp((X - X_a)·(X_b - X_a)/|X_b - X_a|², 0, 1)` and `X_0 = (1-s) X_a + s X_b`
//! (points beyond the ends follow the end node rigidly). At each time the point moves with
//! the beam's interpolated translation and small rotation:
//!
//! ```text
//! u(X, t) = (1-s) u_a + s u_b + θ × (X - X_0),   θ = (1-s) θ_a + s θ_b
//! ```
//!
//! Inputs: `nodes [n, 3]`, `points [p, 3]`, `displacement [N, n, 6]` (node histories, e.g.
//! `beam.periodic`'s). Output: `[N, p, 3]`, the points' displacements (add them to the
//! points for the deformed body; fitting them into the geometry's B-spline space is the
//! geometry module's job). Linear in the displacements; the dependence on node
//! coordinates and points (through `s` and `X_0`) is differentiated exactly with dual
//! numbers ([`crate::numeric::Dual`]). The segment choice is fixed by the values (a point
//! equidistant from two segments, or projecting onto a segment end, is a kink).

use crate::numeric::{Dual, Real};
use eel_runtime::operator::{InputCotangents, OutputTangents, expect_arity};
use eel_runtime::{
    Arity, DerivArgs, OpError, OpInfo, Operator, Registry, Saved, Shape, Tensor, Uses,
};
use std::sync::Arc;

const NAME: &str = "beam.body_displacements";

/// The body-point displacement operator.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct BodyDisplacements;

fn seg_param<T: Real>(xa: [T; 3], xb: [T; 3], xp: [T; 3]) -> T {
    let d: [T; 3] = std::array::from_fn(|i| xb[i] - xa[i]);
    let r: [T; 3] = std::array::from_fn(|i| xp[i] - xa[i]);
    let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    let s = (r[0] * d[0] + r[1] * d[1] + r[2] * d[2]) / dd;
    if s.val() < 0.0 {
        T::cst(0.0)
    } else if s.val() > 1.0 {
        T::cst(1.0)
    } else {
        s
    }
}

/// The nearest segment (first node index) of the chain to `x`.
fn nearest_segment(nodes: &[[f64; 3]], x: [f64; 3]) -> usize {
    let mut best = (f64::INFINITY, 0);
    for e in 0..nodes.len() - 1 {
        let s = seg_param(nodes[e], nodes[e + 1], x);
        let d2: f64 = (0..3)
            .map(|i| {
                let q = (1.0 - s) * nodes[e][i] + s * nodes[e + 1][i] - x[i];
                q * q
            })
            .sum();
        if d2 < best.0 {
            best = (d2, e);
        }
    }
    best.1
}

/// `u = (1-s) u_a + s u_b + θ × (X - X_0)` for one point and one time.
fn point_motion<T: Real>(xa: [T; 3], xb: [T; 3], xp: [T; 3], qa: [T; 6], qb: [T; 6]) -> [T; 3] {
    let s = seg_param(xa, xb, xp);
    let w = T::cst(1.0) - s;
    let r: [T; 3] = std::array::from_fn(|i| xp[i] - (w * xa[i] + s * xb[i]));
    let th: [T; 3] = std::array::from_fn(|i| w * qa[3 + i] + s * qb[3 + i]);
    let c = [
        th[1] * r[2] - th[2] * r[1],
        th[2] * r[0] - th[0] * r[2],
        th[0] * r[1] - th[1] * r[0],
    ];
    std::array::from_fn(|i| w * qa[i] + s * qb[i] + c[i])
}

struct Plan {
    n: usize,
    p: usize,
    steps: usize,
}

fn plan(inputs: &[&Shape]) -> Result<Plan, OpError> {
    let n = match inputs[0].dims() {
        [n, 3] if *n >= 2 => *n,
        _ => {
            return Err(OpError::shape(
                NAME,
                inputs,
                "nodes must have shape [n, 3] with n >= 2",
            ));
        }
    };
    let p = match inputs[1].dims() {
        [p, 3] => *p,
        _ => {
            return Err(OpError::shape(
                NAME,
                inputs,
                "points must have shape [p, 3]",
            ));
        }
    };
    let steps = match inputs[2].dims() {
        [s, m, 6] if *m == n => *s,
        _ => {
            return Err(OpError::shape(
                NAME,
                inputs,
                format!("displacement must have shape [steps, {n}, 6]"),
            ));
        }
    };
    Ok(Plan { n, p, steps })
}

fn rows3(t: &Tensor) -> Vec<[f64; 3]> {
    t.data().chunks(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn q6(d: &[f64], k: usize, n: usize, node: usize) -> [f64; 6] {
    std::array::from_fn(|c| d[(k * n + node) * 6 + c])
}

impl Operator for BodyDisplacements {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(NAME, inputs, 3)?;
        let pl = plan(inputs)?;
        Ok(vec![Shape::new(&[pl.steps, pl.p, 3])])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let pl = plan(&[inputs[0].shape(), inputs[1].shape(), inputs[2].shape()])?;
        for (t, w) in inputs.iter().zip(["nodes", "points", "displacement"]) {
            if !t.is_finite() {
                return Err(OpError::invalid(
                    NAME,
                    format!("{w} must be finite (got NaN or infinity)"),
                ));
            }
        }
        let nodes = rows3(inputs[0]);
        for e in 0..pl.n - 1 {
            if nodes[e] == nodes[e + 1] {
                return Err(OpError::invalid(
                    NAME,
                    format!("nodes {e} and {} coincide", e + 1),
                ));
            }
        }
        let pts = rows3(inputs[1]);
        let d = inputs[2].data();
        let out = outputs[0].data_mut();
        for (j, &x) in pts.iter().enumerate() {
            let e = nearest_segment(&nodes, x);
            for k in 0..pl.steps {
                let u = point_motion(
                    nodes[e],
                    nodes[e + 1],
                    x,
                    q6(d, k, pl.n, e),
                    q6(d, k, pl.n, e + 1),
                );
                out[(k * pl.p + j) * 3..(k * pl.p + j) * 3 + 3].copy_from_slice(&u);
            }
        }
        Ok(None)
    }

    fn uses(&self, wanted: &[bool]) -> Uses {
        // Geometry is always read (the segment and s); the displacements only for the
        // geometry derivatives.
        let m = 0b011 | if wanted[0] || wanted[1] { 0b100 } else { 0 };
        Uses {
            inputs: eel_runtime::InputUse::Mask(m),
            outputs: false,
        }
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let pl = plan(&[
            args.input_shape(0),
            args.input_shape(1),
            args.input_shape(2),
        ])?;
        let nodes = rows3(args.input(0)?);
        let pts = rows3(args.input(1)?);
        let g = cot[0].data();
        let mut gn = vec![0.0; pl.n * 3];
        let mut gp = vec![0.0; pl.p * 3];
        let mut gd = if wanted[2] {
            Some(vec![0.0; pl.steps * pl.n * 6])
        } else {
            None
        };
        let d = if wanted[0] || wanted[1] {
            Some(args.input(2)?.data())
        } else {
            None
        };
        for (j, &x) in pts.iter().enumerate() {
            let e = nearest_segment(&nodes, x);
            let gj = |k: usize| &g[(k * pl.p + j) * 3..(k * pl.p + j) * 3 + 3];
            if let Some(gd) = gd.as_mut() {
                // Linear in the node states: seed each of the 12 state entries.
                for q in 0..12 {
                    let mut qa = [Dual::cst(0.0); 6];
                    let mut qb = [Dual::cst(0.0); 6];
                    if q < 6 {
                        qa[q] = Dual::new(0.0, 1.0)
                    } else {
                        qb[q - 6] = Dual::new(0.0, 1.0)
                    }
                    let u = point_motion(
                        nodes[e].map(Dual::cst),
                        nodes[e + 1].map(Dual::cst),
                        x.map(Dual::cst),
                        qa,
                        qb,
                    );
                    let node = if q < 6 { e } else { e + 1 };
                    for k in 0..pl.steps {
                        let w: f64 = (0..3).map(|i| u[i].d * gj(k)[i]).sum();
                        gd[(k * pl.n + node) * 6 + q % 6] += w;
                    }
                }
            }
            if let Some(d) = d {
                // Geometry: seeds on X_a, X_b, X (9 directions), summed over time.
                for q in 0..9 {
                    let seed = |base: usize, c: usize| if q == base + c { 1.0 } else { 0.0 };
                    let xa: [Dual; 3] = std::array::from_fn(|c| Dual::new(nodes[e][c], seed(0, c)));
                    let xb: [Dual; 3] =
                        std::array::from_fn(|c| Dual::new(nodes[e + 1][c], seed(3, c)));
                    let xp: [Dual; 3] = std::array::from_fn(|c| Dual::new(x[c], seed(6, c)));
                    let mut s = 0.0;
                    for k in 0..pl.steps {
                        let u = point_motion(
                            xa,
                            xb,
                            xp,
                            q6(d, k, pl.n, e).map(Dual::cst),
                            q6(d, k, pl.n, e + 1).map(Dual::cst),
                        );
                        s += (0..3).map(|i| u[i].d * gj(k)[i]).sum::<f64>();
                    }
                    match q {
                        0..3 => gn[3 * e + q] += s,
                        3..6 => gn[3 * (e + 1) + q - 3] += s,
                        _ => gp[3 * j + q - 6] += s,
                    }
                }
            }
        }
        Ok(vec![
            wanted[0]
                .then(|| Tensor::new(args.input_shape(0).clone(), gn))
                .transpose()?,
            wanted[1]
                .then(|| Tensor::new(args.input_shape(1).clone(), gp))
                .transpose()?,
            gd.map(|v| Tensor::new(args.input_shape(2).clone(), v))
                .transpose()?,
        ]
        .into())
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let pl = plan(&[
            args.input_shape(0),
            args.input_shape(1),
            args.input_shape(2),
        ])?;
        let nodes = rows3(args.input(0)?);
        let pts = rows3(args.input(1)?);
        let geo = tan[0].is_some() || tan[1].is_some();
        let d = if geo {
            Some(args.input(2)?.data())
        } else {
            None
        };
        let z3 = vec![0.0; 3 * pl.n.max(pl.p)];
        let tn = tan[0].map_or(&z3[..], |t| t.data());
        let tp = tan[1].map_or(&z3[..], |t| t.data());
        let mut out = args.zeros(args.output_shape(0));
        for (j, &x) in pts.iter().enumerate() {
            let e = nearest_segment(&nodes, x);
            let xa: [Dual; 3] = std::array::from_fn(|c| {
                Dual::new(nodes[e][c], if geo { tn[3 * e + c] } else { 0.0 })
            });
            let xb: [Dual; 3] = std::array::from_fn(|c| {
                Dual::new(nodes[e + 1][c], if geo { tn[3 * (e + 1) + c] } else { 0.0 })
            });
            let xp: [Dual; 3] =
                std::array::from_fn(|c| Dual::new(x[c], if geo { tp[3 * j + c] } else { 0.0 }));
            for k in 0..pl.steps {
                let st = |node: usize| -> [Dual; 6] {
                    std::array::from_fn(|c| {
                        let v = d.map_or(0.0, |d| d[(k * pl.n + node) * 6 + c]);
                        let t = tan[2].map_or(0.0, |t| t.data()[(k * pl.n + node) * 6 + c]);
                        Dual::new(v, t)
                    })
                };
                let u = point_motion(xa, xb, xp, st(e), st(e + 1));
                for i in 0..3 {
                    out.data_mut()[(k * pl.p + j) * 3 + i] = u[i].d;
                }
            }
        }
        Ok(vec![out].into())
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(NAME.into())
    }
}

pub(crate) fn register(r: &mut Registry) -> Result<(), OpError> {
    r.register(OpInfo::new(
        NAME,
        "displacements of body points moving with the beam's translation and small rotation",
        Arity::Fixed(vec!["nodes", "points", "displacement"]),
        vec![],
        |_| Ok(Arc::new(BodyDisplacements) as Arc<dyn Operator>),
    ))
}
