//! Meshes of the (deformed) body as fixed parametric coordinates in its volume: the panel
//! mesh of the outer surface, the beam's center-line nodes and cross-section wire-frames.
//! Each is located once on the volume named by the `volume` attribute (the baseline) and
//! then evaluated, as a sparse linear map, at whatever control points the operator is
//! given (the output of an FFD), so every discipline's mesh moves with the one geometry.
//! `parametric = true` returns the `(u, v, w)` coordinates instead (for `geometry.fit`).
//!
//! The parametric cube of the body: `u` runs along the body (0 at the tail tip, 1 at the
//! nose), `v` along the height (0 at the bottom face, y < 0), `w` along the width (0 at
//! the face with z < 0). Its boundary is the outer surface: the side faces `w = 0, 1`,
//! the bottom and top faces `v = 0, 1` and the end faces `u = 0` (tail) and `u = 1`
//! (nose). Output layouts, orderings and the panel orientation are in
//! `docs/stdlib-geometry.md`.
//!
//! **Panel mesh** `[A + 1, S + 1, 3]` (A = `around`, S = `span`): a structured grid whose
//! first index wraps around the body in the x-z plane, from the trailing edge (the center
//! line of the tail's end face, `u = 0, w = 1/2`) along the z < 0 side to the nose and
//! back along the z > 0 side to the trailing edge (rows 0 and A coincide), and whose second
//! index runs from the bottom center line (`v = 0, w = 1/2`) over the flank to the top
//! center line (`v = 1, w = 1/2`), where the two sides' rows meet. Half of the wrap has
//! `tail` panels on the tail face, `A/2 - tail - nose` on the side and `nose` on the nose
//! face; the span has `cap` panels on the bottom face, `S - 2 cap` on the flank and `cap`
//! on the top face. The cap rows of the end-face columns fan out to the center line, so a
//! few panels next to the trailing edge and the nose tip are triangles (one edge of zero
//! length).
//!
//! **Beam nodes** `[n, 3]`: the points `(u_i, 1/2, 1/2)` of the parametric center line
//! with `x = x_i` on the baseline (stations beyond the body's ends are clamped to them).
//!
//! **Sections** `[n, nv + 1, nw + 1, 3]`: at each station, a structured grid over the
//! cross-section, `(v, w)` uniform in `[0, 1]²`, each node at the `u` where the baseline's
//! `x(u, v, w) = x_i` (a planar cut of the baseline; clamped to an end face where the
//! station lies beyond it). Its boundary is the section's outline.

use super::bspline::BSpline;
use super::error::{GeoResult, GeometryError};
use super::linear::Constant;
use super::{count_attr, cp_shape, evaluation_op, mesh_size, volume_attr, volume_spec};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, Attrs, OpError, OpInfo, Operator, Registry, Shape, Tensor,
};
use std::sync::Arc;

/// The beam's node stations along x (m), PHYSICS.md §2: the head 0.278..0.218, module 1
/// 0.218..0.150, module 2 0.126..0.058, module 3 0.034..-0.034 and the tail
/// -0.053..-0.181, with a node in the middle of the head and of each module and two
/// elements in the tail.
pub const BEAM_STATIONS: [f64; 14] = [
    0.278, 0.248, 0.218, 0.184, 0.150, 0.126, 0.092, 0.058, 0.034, 0.0, -0.034, -0.053, -0.117,
    -0.181,
];

/// The parameter `u` in `[0, 1]` where `x(u, v, w) = x` on the line of fixed `(v, w)`: the
/// first crossing from the tail, refined by safeguarded Newton steps; an `x` beyond the
/// line's range is clamped to the nearer end.
pub fn u_at_x(body: &BSpline, v: f64, w: f64, x: f64) -> f64 {
    const N: usize = 64;
    let xs = |u: f64| body.evaluate(&[u, v, w])[0];
    let mut prev = (0.0, xs(0.0) - x);
    if prev.1 == 0.0 {
        return 0.0;
    }
    let (mut lo_x, mut hi_x) = (prev.1, prev.1);
    for i in 1..=N {
        let u = i as f64 / N as f64;
        let f = xs(u) - x;
        lo_x = lo_x.min(f);
        hi_x = hi_x.max(f);
        if f == 0.0 {
            return u;
        }
        if (f > 0.0) != (prev.1 > 0.0) {
            return refine(body, v, w, x, prev, (u, f));
        }
        prev = (u, f);
    }
    // No crossing: the station lies beyond the line; the end nearer in x.
    let (f0, f1) = (xs(0.0) - x, xs(1.0) - x);
    if f0.abs() <= f1.abs() { 0.0 } else { 1.0 }
}

/// Newton with bisection inside the bracket `(a, fa)`, `(b, fb)`.
fn refine(body: &BSpline, v: f64, w: f64, x: f64, a: (f64, f64), b: (f64, f64)) -> f64 {
    let (mut a, mut b) = (a, b);
    let mut u = 0.5 * (a.0 + b.0);
    for _ in 0..100 {
        let f = body.evaluate(&[u, v, w])[0] - x;
        if f == 0.0 {
            return u;
        }
        if (f > 0.0) == (a.1 > 0.0) {
            a = (u, f);
        } else {
            b = (u, f);
        }
        let d = body.derivative(&[u, v, w], &[1, 0, 0])[0];
        let mut next = u - f / d;
        if !(next > a.0.min(b.0) && next < a.0.max(b.0) && next.is_finite()) {
            next = 0.5 * (a.0 + b.0);
        }
        if (next - u).abs() <= 1e-16 || (a.0 - b.0).abs() <= 1e-16 {
            return next;
        }
        u = next;
    }
    u
}

/// Counts of the panel mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PanelMeshOptions {
    /// Panels around the wrap (even).
    pub around: usize,
    /// Panels from the bottom to the top center line.
    pub span: usize,
    /// Panels on each half of the tail's end face.
    pub tail: usize,
    /// Panels on each half of the nose's end face.
    pub nose: usize,
    /// Panels on each of the bottom and top faces.
    pub cap: usize,
    /// Clustering of the side panels toward the tail and the nose, `c ∈ [0, 1]`: the side
    /// node `s = i / side` sits at `u = (1 - c) s + c (1 - cos π s) / 2` (0: uniform in
    /// `u`; 1: cosine spacing, the panel method's classic choice for edges).
    pub clustering: f64,
}

impl Default for PanelMeshOptions {
    fn default() -> Self {
        PanelMeshOptions {
            around: 42,
            span: 8,
            tail: 1,
            nose: 2,
            cap: 1,
            clustering: 0.0,
        }
    }
}

impl PanelMeshOptions {
    /// Panels along each side (`around / 2 - tail - nose`).
    pub fn side(&self) -> usize {
        (self.around / 2).saturating_sub(self.tail + self.nose)
    }

    /// Panels on the flank (`span - 2 cap`).
    pub fn flank(&self) -> usize {
        self.span.saturating_sub(2 * self.cap)
    }

    fn validate(&self) -> GeoResult<()> {
        if self.around % 2 != 0 {
            return Err(GeometryError::invalid(format!(
                "`around` must be even (the two sides mirror each other), got {}",
                self.around
            )));
        }
        if self.tail == 0 || self.nose == 0 || self.cap == 0 {
            return Err(GeometryError::invalid(
                "`tail`, `nose` and `cap` must be at least 1",
            ));
        }
        if !(0.0..=1.0).contains(&self.clustering) {
            return Err(GeometryError::invalid(format!(
                "`clustering` must be in [0, 1], got {}",
                self.clustering
            )));
        }
        if self.side() == 0 || self.flank() == 0 {
            return Err(GeometryError::invalid(format!(
                "{} around and {} along the span leave no panel on the side or the flank (around/2 must exceed tail + nose, span must exceed 2 cap)",
                self.around, self.span
            )));
        }
        Ok(())
    }
}

/// The parametric coordinates of the panel mesh nodes, `[around + 1][span + 1]` triples.
pub fn panel_params(o: &PanelMeshOptions) -> GeoResult<Vec<f64>> {
    o.validate()?;
    let (nt, ns, nn, nc, nf) = (o.tail, o.side(), o.nose, o.cap, o.flank());
    let half = o.around / 2;
    // Where the cap strips of the end faces end on the center line (one side panel in).
    let delta = 1.0 / ns as f64;
    // The wrap node a of the z < 0 half: its (u, w) on the ring and its center-line point.
    let ring = |a: usize| -> ([f64; 2], f64) {
        if a <= nt {
            let f = a as f64 / nt as f64;
            ([0.0, 0.5 * (1.0 - f)], delta * f)
        } else if a <= nt + ns {
            let t = (a - nt) as f64 / ns as f64;
            let c = o.clustering;
            let u = (1.0 - c) * t + c * 0.5 * (1.0 - (std::f64::consts::PI * t).cos());
            ([u, 0.0], delta + (1.0 - 2.0 * delta) * u)
        } else {
            let f = (a - nt - ns) as f64 / nn as f64;
            ([1.0, 0.5 * f], 1.0 - delta + delta * f)
        }
    };
    let mut out = Vec::with_capacity((o.around + 1) * (o.span + 1) * 3);
    for a in 0..=o.around {
        let (mirror, h) = if a <= half {
            (false, a)
        } else {
            (true, o.around - a)
        };
        let ([u, w0], uc) = ring(h);
        let w = if mirror { 1.0 - w0 } else { w0 };
        for j in 0..=o.span {
            let p = if j <= nc {
                // Bottom face, from the center line (j = 0) out to the flank's edge.
                let f = j as f64 / nc as f64;
                [uc + f * (u - uc), 0.0, 0.5 + f * (w - 0.5)]
            } else if j <= nc + nf {
                [u, (j - nc) as f64 / nf as f64, w]
            } else {
                let f = (j - nc - nf) as f64 / nc as f64;
                [u + f * (uc - u), 1.0, w + f * (0.5 - w)]
            };
            out.extend(p);
        }
    }
    Ok(out)
}

/// The parametric coordinates of the beam nodes at `stations` (x values) on `body`.
pub fn beam_params(body: &BSpline, stations: &[f64]) -> Vec<f64> {
    stations
        .iter()
        .flat_map(|&x| [u_at_x(body, 0.5, 0.5, x), 0.5, 0.5])
        .collect()
}

/// The parametric coordinates of the section grids, `[station][nv + 1][nw + 1]` triples.
pub fn section_params(body: &BSpline, stations: &[f64], nv: usize, nw: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(stations.len() * (nv + 1) * (nw + 1) * 3);
    for &x in stations {
        for i in 0..=nv {
            let v = i as f64 / nv as f64;
            for k in 0..=nw {
                let w = k as f64 / nw as f64;
                out.extend([u_at_x(body, v, w, x), v, w]);
            }
        }
    }
    out
}

/// The mesh operator: the evaluation at `params` with output shape `dims ++ [3]`, or the
/// parametric coordinates themselves.
fn mesh_op(
    name: &str,
    v: &BSpline,
    params: Vec<f64>,
    dims: &[usize],
    a: &Attrs,
) -> Result<Arc<dyn Operator>, OpError> {
    mesh_size(name, dims)?;
    let mut d = dims.to_vec();
    d.push(3);
    let shape = Shape::from(d);
    if a.bool(name, "parametric")? {
        let t = Tensor::new(shape, params).map_err(|e| OpError::invalid(name, e.to_string()))?;
        return Ok(Arc::new(Constant::ignoring(name, t, cp_shape(v))) as Arc<dyn Operator>);
    }
    evaluation_op(name, v, &params, &[0, 0, 0], Some(shape))
}

fn stations(op: &str, a: &Attrs) -> Result<Vec<f64>, OpError> {
    let x = a.floats(op, "x")?;
    if x.is_empty() || x.iter().any(|s| !s.is_finite()) {
        return Err(OpError::invalid(op, "`x` must list finite stations"));
    }
    Ok(x)
}

fn parametric() -> AttrSpec {
    AttrSpec::optional("parametric", AttrKind::Bool, Attr::Bool(false))
}

pub(crate) fn register(r: &mut Registry) {
    let d = PanelMeshOptions::default();
    let int =
        |name: &'static str, v: usize| AttrSpec::optional(name, AttrKind::Int, Attr::Int(v as i64));
    r.register(OpInfo::new(
        "geometry.panel_mesh",
        "structured quad panel mesh [around + 1, span + 1, 3] of the body's outer surface, trailing edge at the tail tip",
        Arity::Fixed(vec!["control_points"]),
        vec![
            volume_spec(),
            int("around", d.around),
            int("span", d.span),
            int("tail", d.tail),
            int("nose", d.nose),
            int("cap", d.cap),
            AttrSpec::optional("clustering", AttrKind::Float, Attr::Float(d.clustering)),
            parametric(),
        ],
        |a| {
            let op = "geometry.panel_mesh";
            let v = volume_attr(op, a)?;
            let o = PanelMeshOptions {
                around: count_attr(op, a, "around", 2)?,
                span: count_attr(op, a, "span", 1)?,
                tail: count_attr(op, a, "tail", 1)?,
                nose: count_attr(op, a, "nose", 1)?,
                cap: count_attr(op, a, "cap", 1)?,
                clustering: a.float(op, "clustering")?,
            };
            mesh_size(op, &[o.around + 1, o.span + 1])?;
            let t = panel_params(&o).map_err(|e| e.at(op))?;
            mesh_op(op, &v, t, &[o.around + 1, o.span + 1], a)
        },
    ))
    .expect("geometry names are unique");
    r.register(OpInfo::new(
        "geometry.beam_nodes",
        "beam center-line nodes [n, 3] at the x stations (PHYSICS.md §2 by default)",
        Arity::Fixed(vec!["control_points"]),
        vec![
            volume_spec(),
            AttrSpec::optional("x", AttrKind::Floats, Attr::Floats(BEAM_STATIONS.to_vec())),
            parametric(),
        ],
        |a| {
            let op = "geometry.beam_nodes";
            let v = volume_attr(op, a)?;
            let x = stations(op, a)?;
            mesh_op(op, &v, beam_params(&v, &x), &[x.len()], a)
        },
    ))
    .expect("geometry names are unique");
    r.register(OpInfo::new(
        "geometry.sections",
        "cross-section wire-frames [n, nv + 1, nw + 1, 3] (structured grids over (v, w)) at the x stations",
        Arity::Fixed(vec!["control_points"]),
        vec![
            volume_spec(),
            AttrSpec::optional("x", AttrKind::Floats, Attr::Floats(BEAM_STATIONS.to_vec())),
            int("nv", 16),
            int("nw", 8),
            parametric(),
        ],
        |a| {
            let op = "geometry.sections";
            let v = volume_attr(op, a)?;
            let x = stations(op, a)?;
            let nv = count_attr(op, a, "nv", 1)?;
            let nw = count_attr(op, a, "nw", 1)?;
            mesh_size(op, &[x.len(), nv + 1, nw + 1])?;
            mesh_op(op, &v, section_params(&v, &x, nv, nw), &[x.len(), nv + 1, nw + 1], a)
        },
    ))
    .expect("geometry names are unique");
}

/// Quad panels of a structured node grid `[na + 1][nb + 1]` (three coordinates per node):
/// per panel `(a, b)` the centroid of its four nodes, the unit normal
/// `n = (P[a][b+1] - P[a+1][b]) x (P[a+1][b+1] - P[a][b])` normalized, and the area
/// `|n| / 2` (exact for planar quads). For the panel mesh this normal points out of the
/// body.
pub fn quad_panels(nodes: &[f64], na: usize, nb: usize) -> Vec<([f64; 3], [f64; 3], f64)> {
    let p = |a: usize, b: usize| {
        let i = (a * (nb + 1) + b) * 3;
        [nodes[i], nodes[i + 1], nodes[i + 2]]
    };
    let sub = |x: [f64; 3], y: [f64; 3]| [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
    let mut out = Vec::with_capacity(na * nb);
    for a in 0..na {
        for b in 0..nb {
            let (p00, p10, p11, p01) = (p(a, b), p(a + 1, b), p(a + 1, b + 1), p(a, b + 1));
            let d1 = sub(p01, p10);
            let d2 = sub(p11, p00);
            let n = [
                d1[1] * d2[2] - d1[2] * d2[1],
                d1[2] * d2[0] - d1[0] * d2[2],
                d1[0] * d2[1] - d1[1] * d2[0],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            let c = [
                0.25 * (p00[0] + p10[0] + p11[0] + p01[0]),
                0.25 * (p00[1] + p10[1] + p11[1] + p01[1]),
                0.25 * (p00[2] + p10[2] + p11[2] + p01[2]),
            ];
            let unit = if len > 0.0 {
                [n[0] / len, n[1] / len, n[2] / len]
            } else {
                [0.0; 3]
            };
            out.push((c, unit, 0.5 * len));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{baseline_path, control_points, load_volume};
    use eel_runtime::Graph;
    use eel_runtime::check::Rng;

    /// Central differences along a random direction of all 34425 control point numbers
    /// against the forward-mode derivative, and the dot-product test of the two modes
    /// (`geometry.evaluate` has the entry-by-entry check of the same linear map).
    fn directional_check(op: Arc<dyn Operator>, x: &Tensor, rng: &mut Rng) {
        let mut g = Graph::new();
        let i = g.input("cp", x.shape().clone()).unwrap();
        let y = g.apply(op, &[i]).unwrap()[0];
        g.output("y", y).unwrap();
        let prog = g.compile().unwrap();
        let mut ev = prog.evaluator();
        let dir = rng.tensor(x.shape().clone(), -1.0, 1.0);
        let h = 1e-3;
        let shifted = |s: f64| {
            let mut t = x.clone();
            for (a, b) in t.data_mut().iter_mut().zip(dir.data()) {
                *a += s * b;
            }
            t
        };
        let fp = ev.eval(&[shifted(h)]).unwrap().remove(0);
        let fm = ev.eval(&[shifted(-h)]).unwrap().remove(0);
        let out = ev.linearize(std::slice::from_ref(x), &[0], &[0]).unwrap();
        let jv = ev.jvp(std::slice::from_ref(&dir)).unwrap().remove(0);
        let scale = jv.max_abs();
        for (k, (a, b)) in fp.data().iter().zip(fm.data()).enumerate() {
            let fd = (a - b) / (2.0 * h);
            assert!(
                (fd - jv.data()[k]).abs() <= 1e-10 * scale,
                "{fd} vs {}",
                jv.data()[k]
            );
        }
        let w = rng.tensor(out[0].shape().clone(), -1.0, 1.0);
        let vj = ev.vjp(std::slice::from_ref(&w)).unwrap().remove(0);
        let (l, r) = (vj.dot(&dir), w.dot(&jv));
        assert!((l - r).abs() <= 1e-13 * l.abs().max(r.abs()), "{l} vs {r}");
    }

    fn evaluate(v: &BSpline, t: &[f64]) -> Vec<f64> {
        v.evaluate_many(t).unwrap()
    }

    #[test]
    fn the_panel_mesh_is_closed_and_its_normals_point_outward() {
        let v = load_volume(&baseline_path()).unwrap();
        let o = PanelMeshOptions::default();
        let t = panel_params(&o).unwrap();
        let (na, nb) = (o.around, o.span);
        assert_eq!(t.len(), (na + 1) * (nb + 1) * 3);
        let x = evaluate(&v, &t);
        let node = |a: usize, b: usize| &x[(a * (nb + 1) + b) * 3..(a * (nb + 1) + b) * 3 + 3];
        // The trailing edge: rows 0 and `around` coincide, on the tail's end face.
        for b in 0..=nb {
            assert_eq!(node(0, b), node(na, b));
        }
        // The two sides meet on the bottom and top center lines.
        for a in 0..=na {
            assert_eq!(node(a, 0), node(na - a, 0));
            assert_eq!(node(a, nb), node(na - a, nb));
        }
        // Divergence theorem: (1/3) sum (c . n) A is the enclosed volume, positive for
        // outward normals, and sum n A = 0 for a closed surface.
        let panels = quad_panels(&x, na, nb);
        let vol: f64 = panels
            .iter()
            .map(|(c, n, a)| (c[0] * n[0] + c[1] * n[1] + c[2] * n[2]) * a / 3.0)
            .sum();
        let area: f64 = panels.iter().map(|p| p.2).sum();
        let mut flux = [0.0; 3];
        for (_, n, a) in &panels {
            for q in 0..3 {
                flux[q] += n[q] * a;
            }
        }
        // The body: 0.45 m long, about 66 x 40 mm at the modules.
        assert!(vol > 5e-4 && vol < 1.5e-3, "enclosed volume {vol}");
        for q in 0..3 {
            assert!(
                flux[q].abs() < 1e-3 * area,
                "net flux {flux:?} of area {area}"
            );
        }
        // Every panel on the z < 0 flank has n_z < 0, on the z > 0 flank n_z > 0.
        let (nt, ns, nc) = (o.tail, o.side(), o.cap);
        for a in nt + 1..nt + ns - 1 {
            for b in nc + 1..nb - nc - 1 {
                assert!(
                    panels[a * nb + b].1[2] < -0.5,
                    "panel ({a}, {b}) {:?}",
                    panels[a * nb + b]
                );
                let m = na - 1 - a;
                assert!(panels[m * nb + b].1[2] > 0.5);
            }
        }
        // Only panels next to the trailing edge and the nose tip are degenerate
        // (triangles: one zero-length edge), none has zero area.
        assert!(panels.iter().all(|p| p.2 > 0.0));
    }

    #[test]
    fn beam_nodes_and_sections_sit_at_their_stations() {
        let v = load_volume(&baseline_path()).unwrap();
        let tb = beam_params(&v, &BEAM_STATIONS);
        let xb = evaluate(&v, &tb);
        for (i, &s) in BEAM_STATIONS.iter().enumerate() {
            let x = xb[3 * i];
            if (-0.17..0.27).contains(&s) {
                assert!((x - s).abs() < 1e-14, "station {s}: node at {x}");
            }
            // On the center line: y and z near 0.
            assert!(xb[3 * i + 1].abs() < 2e-3 && xb[3 * i + 2].abs() < 1e-3);
        }
        // The last station (-0.181) lies beyond the tail: clamped to u = 0.
        assert_eq!(tb[3 * 13], 0.0);
        let (nv, nw) = (16, 8);
        let ts = section_params(&v, &[0.0, 0.1], nv, nw);
        let xs = evaluate(&v, &ts);
        assert!(
            xs.chunks(3)
                .all(|p| p[0].abs() < 1e-14 || (p[0] - 0.1).abs() < 1e-14)
        );
        // The section at x = 0: about 66.5 mm tall and 40.2 mm wide.
        let at =
            |iv: usize, iw: usize| &xs[((iv * (nw + 1)) + iw) * 3..((iv * (nw + 1)) + iw) * 3 + 3];
        let h = at(nv, nw / 2)[1] - at(0, nw / 2)[1];
        let w = at(nv / 2, nw)[2] - at(nv / 2, 0)[2];
        assert!((h - 0.0665).abs() < 0.01 * 0.0665, "height {h}");
        assert!((w - 0.0402).abs() < 0.01 * 0.0402, "width {w}");
    }

    #[test]
    fn mesh_operators_evaluate_and_differentiate() {
        let r = crate::registry();
        let v = load_volume(&baseline_path()).unwrap();
        let base = Attrs::new().with("volume", Attr::Str(baseline_path().display().to_string()));
        let mut rng = Rng::new(5);
        let cp = control_points(&v);
        let mut moved = cp.clone();
        for x in moved.data_mut() {
            *x += rng.uniform(-1e-3, 1e-3);
        }
        for (name, attrs, shape) in [
            (
                "geometry.panel_mesh",
                base.clone()
                    .with("around", Attr::Int(12))
                    .with("span", Attr::Int(4)),
                vec![13, 5, 3],
            ),
            (
                "geometry.beam_nodes",
                base.clone().with("x", Attr::Floats(vec![0.1, 0.0])),
                vec![2, 3],
            ),
            (
                "geometry.sections",
                base.clone()
                    .with("x", Attr::Floats(vec![0.05]))
                    .with("nv", Attr::Int(2))
                    .with("nw", Attr::Int(2)),
                vec![1, 3, 3, 3],
            ),
        ] {
            let op = r.build(name, &attrs).unwrap();
            let mut g = Graph::new();
            let x = g.input("cp", cp.shape().clone()).unwrap();
            let y = g.apply(op.clone(), &[x]).unwrap()[0];
            assert_eq!(g.shape(y).unwrap().dims(), &shape[..], "{name}");
            directional_check(op, &moved, &mut rng);
            // The parametric form is a constant of the same shape.
            let op = r
                .build(name, &attrs.clone().with("parametric", Attr::Bool(true)))
                .unwrap();
            let mut g = Graph::new();
            let x = g.input("cp", cp.shape().clone()).unwrap();
            let y = g.apply(op, &[x]).unwrap()[0];
            g.output("t", y).unwrap();
            let t = g
                .compile()
                .unwrap()
                .evaluator()
                .eval(std::slice::from_ref(&cp))
                .unwrap();
            assert_eq!(t[0].dims(), &shape[..]);
            assert!(t[0].data().iter().all(|&u| (0.0..=1.0).contains(&u)));
        }
        let e = r
            .build(
                "geometry.panel_mesh",
                &base.clone().with("around", Attr::Int(7)),
            )
            .unwrap_err();
        assert!(e.to_string().contains("`around` must be even"), "{e}");
        let e = r
            .build("geometry.panel_mesh", &base.with("span", Attr::Int(2)))
            .unwrap_err();
        assert!(e.to_string().contains("leave no panel"), "{e}");
    }
    #[test]
    fn clustering_moves_the_side_nodes_to_cosine_spacing() {
        let base = PanelMeshOptions::default();
        let o = PanelMeshOptions {
            clustering: 1.0,
            ..base
        };
        let (uni, cos) = (panel_params(&base).unwrap(), panel_params(&o).unwrap());
        let ns = o.side();
        let stride = (o.span + 1) * 3;
        // Wrap node a = tail + i on the z < 0 side, at the flank's first node (j = cap + 1).
        let u_at = |t: &[f64], i: usize| t[(o.tail + i) * stride + (o.cap + 1) * 3];
        let mut moved = 0.0f64;
        for i in 0..=ns {
            let s = i as f64 / ns as f64;
            assert!((u_at(&uni, i) - s).abs() < 1e-15);
            let c = 0.5 * (1.0 - (std::f64::consts::PI * s).cos());
            assert!(
                (u_at(&cos, i) - c).abs() < 1e-15,
                "node {i}: {} vs {c}",
                u_at(&cos, i)
            );
            moved = moved.max((c - s).abs());
        }
        assert!(moved > 0.05);
        // Half clustering is the average of the two.
        let h = panel_params(&PanelMeshOptions {
            clustering: 0.5,
            ..base
        })
        .unwrap();
        for i in 0..=ns {
            let want = 0.5 * (u_at(&uni, i) + u_at(&cos, i));
            assert!((u_at(&h, i) - want).abs() < 1e-15);
        }
        for bad in [-0.1, 1.5, f64::NAN] {
            let e = panel_params(&PanelMeshOptions {
                clustering: bad,
                ..base
            })
            .unwrap_err();
            assert!(
                e.to_string().contains("`clustering` must be in [0, 1]"),
                "{e}"
            );
        }
    }
}
