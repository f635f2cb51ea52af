//! `geometry.embed`: a point cloud (an FEM mesh, say) embedded in a B-spline volume once,
//! then moved with the volume's control points by a constant sparse linear map.
//!
//! Each point `X_a` is projected once, when the operator is built, onto the volume given
//! by the `volume` attribute (the baseline): `t_a = argmin |P_0(t) - X_a|` over the unit
//! cube (`project.rs`). A point inside the volume has `P_0(t_a) = X_a`; a point outside
//! (the corners of a box-shaped mesh around a rounded body) keeps its offset
//! `r_a = X_a - P_0(t_a)` as parametric coordinates of the first-order extension,
//! `delta_a = J_0(t_a)^-1 r_a` with `J_0 = dP_0/dt`. The points of a design with control
//! points `C` are then
//!
//! `x_a = P_C(t_a) + J_C(t_a) delta_a = sum_i [N_i(t_a) + delta_a . grad N_i(t_a)] C_i`,
//!
//! linear in `C` with constant weights: the vjp is the transpose, the jvp the map itself,
//! and the baseline gives the points back exactly (`x_a = X_a` up to round-off, for
//! points inside and outside alike). The extension makes the map smooth across the
//! volume's boundary: clamping outside points onto the surface instead would give them
//! the surface's displacement and shear the thin layer of elements between them and the
//! interior (inverting tetrahedra when the design moves the surface by millimetres).
//!
//! Where the extension is ill-conditioned (a projection onto a degenerate edge of the
//! volume, such as the rounded section's corners, where two parametric directions map to
//! nearly the same tangent and `J_0` is nearly singular: `|delta|_inf > 0.05` or `J_0
//! delta` not reproducing the offset to round-off), the point keeps `r_a` as a constant
//! offset instead, `x_a = P_C(t_a) + r_a`: it moves with its projection (the output is
//! then affine in `C`, the derivatives are the same linear map).
//!
//! A point farther than `max_relative_distance` times the diagonal of the control points'
//! bounding box is a build error naming the point and its distance, as is a singular
//! volume Jacobian at an outside point's projection.

use super::bspline::BSpline;
use super::error::{GeoResult, GeometryError};
use super::linear::LinearMap;
use super::project::{Projector, for_each_term, local};
use super::sparse::BasisMatrix;
use super::{cp_shape, volume_attr, volume_spec};
use eel_runtime::operator::{InputCotangents, OutputTangents};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, Attrs, DerivArgs, OpError, OpInfo, Operator, Registry, Saved,
    Shape, Tensor, Uses,
};
use rayon::prelude::*;
use std::sync::Arc;

const NAME: &str = "geometry.embed";

/// The largest parametric extension offset used (beyond it the point keeps a constant
/// offset instead).
const MAX_DELTA: f64 = 0.05;

/// The embedding of points in a volume: parametric coordinates, extension offsets and
/// the distances of the points from the volume.
#[derive(Clone, Debug, PartialEq)]
pub struct Embedding {
    /// `t_a` per point.
    pub t: Vec<[f64; 3]>,
    /// `delta_a` per point (zero inside the volume, up to the projection's round-off).
    pub delta: Vec<[f64; 3]>,
    /// `|X_a - P_0(t_a)|` per point.
    pub distance: Vec<f64>,
    /// A constant offset per point: `r_a` where the extension is ill-conditioned (a
    /// projection onto a degenerate edge of the volume, where `J_0` is nearly singular),
    /// zero elsewhere.
    pub offset: Vec<[f64; 3]>,
}

/// Embeds `points` (flat `x, y, z` triples) in `v`. Errors name the first point that is
/// too far from the volume or whose extension is singular.
pub fn embed(v: &BSpline, points: &[f64], max_relative_distance: f64) -> GeoResult<Embedding> {
    if points.is_empty() || points.len() % 3 != 0 {
        return Err(GeometryError::invalid(format!(
            "`points` must be a non-empty list of (x, y, z) triples, got {} numbers",
            points.len()
        )));
    }
    if let Some(x) = points.iter().find(|x| !x.is_finite()) {
        return Err(GeometryError::invalid(format!(
            "`points` holds a non-finite number ({x})"
        )));
    }
    if max_relative_distance.is_nan() || max_relative_distance <= 0.0 {
        return Err(GeometryError::invalid(format!(
            "`max_relative_distance` must be positive, got {max_relative_distance}"
        )));
    }
    let proj = Projector::new(v)?;
    let limit = max_relative_distance * proj.size();
    /// One point's parametric coordinates, extension offset, distance, constant offset.
    type Row = ([f64; 3], [f64; 3], f64, [f64; 3]);
    let rows: Vec<GeoResult<Row>> = points
        .par_chunks(3)
        .enumerate()
        .map(|(a, x)| {
            let x = [x[0], x[1], x[2]];
            let p = proj.project(x);
            if p.distance > limit {
                return Err(GeometryError::invalid(format!(
                    "point {a} ({:.6e}, {:.6e}, {:.6e}) is {:.3e} from the volume (nearest point ({:.6e}, {:.6e}, {:.6e})), more than max_relative_distance x the size ({limit:.3e})",
                    x[0], x[1], x[2], p.distance, p.point[0], p.point[1], p.point[2]
                )));
            }
            let l = local(v, &p.t);
            let r = nalgebra::Vector3::new(x[0] - l.p[0], x[1] - l.p[1], x[2] - l.p[2]);
            let zero = nalgebra::Vector3::zeros();
            let delta = if r.norm() == 0.0 {
                zero
            } else {
                l.j.lu().solve(&r).unwrap_or(zero)
            };
            // The extension is used where it is well conditioned: a small parametric
            // offset that reproduces r to round-off. Elsewhere (degenerate edges of the
            // volume) the point keeps its offset as a constant: it moves with its
            // projection.
            let exact = (l.j * delta - r).norm() <= 1e-12 * proj.size();
            if exact && delta.amax() <= MAX_DELTA {
                Ok((p.t, [delta[0], delta[1], delta[2]], p.distance, [0.0; 3]))
            } else {
                Ok((p.t, [0.0; 3], p.distance, [r[0], r[1], r[2]]))
            }
        })
        .collect();
    let mut e = Embedding {
        t: Vec::with_capacity(rows.len()),
        delta: Vec::with_capacity(rows.len()),
        distance: Vec::with_capacity(rows.len()),
        offset: Vec::with_capacity(rows.len()),
    };
    for r in rows {
        let (t, d, dist, off) = r?;
        e.t.push(t);
        e.delta.push(d);
        e.distance.push(dist);
        e.offset.push(off);
    }
    Ok(e)
}

/// The sparse map `x_a = sum_i [N_i(t_a) + delta_a . grad N_i(t_a)] C_i` of an embedding.
pub fn embedding_matrix(v: &BSpline, e: &Embedding) -> BasisMatrix {
    let mut row_ptr = vec![0];
    let mut cols = Vec::new();
    let mut vals = Vec::new();
    for (t, d) in e.t.iter().zip(&e.delta) {
        for_each_term(v, t, |idx, n| {
            cols.push(idx as u32);
            vals.push(n[0] + d[0] * n[1] + d[1] * n[2] + d[2] * n[3]);
        });
        row_ptr.push(cols.len());
    }
    BasisMatrix::from_csr(e.t.len(), v.n_control_points(), row_ptr, cols, vals)
}

fn build(a: &Attrs) -> Result<Arc<dyn Operator>, OpError> {
    let v = volume_attr(NAME, a)?;
    let points = a.floats(NAME, "points")?;
    let rel = a.float(NAME, "max_relative_distance")?;
    let e = embed(&v, &points, rel).map_err(|e| e.at(NAME))?;
    let map = embedding_matrix(&v, &e);
    let n = e.t.len();
    let linear = LinearMap::new(NAME, Arc::new(map), 3, cp_shape(&v), Shape::new(&[n, 3]))?;
    Ok(Arc::new(Embed {
        linear,
        offset: e.offset.iter().flatten().copied().collect(),
    }) as Arc<dyn Operator>)
}

/// `geometry.embed`: the linear map plus the constant offsets (derivatives: the map's).
#[derive(Debug)]
struct Embed {
    linear: LinearMap,
    offset: Vec<f64>,
}

impl Operator for Embed {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        if inputs.len() == 1 && inputs[0].dims().len() != 4 {
            return Err(OpError::shape(
                NAME,
                inputs,
                "the control points must be [n_u, n_v, n_w, 3] (no batch)",
            ));
        }
        self.linear.output_shapes(inputs)
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        out: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let s = self.linear.forward(inputs, out, save)?;
        for (y, o) in out[0].data_mut().iter_mut().zip(&self.offset) {
            *y += o;
        }
        Ok(s)
    }

    fn uses(&self, wanted: &[bool]) -> Uses {
        self.linear.uses(wanted)
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        self.linear.vjp(args, cot, wanted)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        self.linear.jvp(args, tan)
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

/// Registers `geometry.embed`.
pub(crate) fn register(r: &mut Registry) {
    r.register(OpInfo::new(
        NAME,
        "points [n, 3] embedded once in the volume (projection, first-order extension outside) and moved with its control points: a constant sparse linear map",
        Arity::Fixed(vec!["control_points"]),
        vec![
            volume_spec(),
            AttrSpec::required("points", AttrKind::Floats),
            AttrSpec::optional("max_relative_distance", AttrKind::Float, Attr::Float(0.01)),
        ],
        build,
    ))
    .expect("geometry names are unique");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{baseline_path, control_points, load_volume};
    use eel_runtime::check::Rng;
    use eel_runtime::{CheckOptions, check_operator};

    /// Points inside the robot's body and a few just outside its faces and edges.
    fn cloud() -> Vec<f64> {
        let v = load_volume(&baseline_path()).unwrap();
        let mut rng = Rng::new(5);
        let mut p = Vec::new();
        for _ in 0..40 {
            p.extend([
                rng.uniform(-0.05, 0.2),
                rng.uniform(-0.02, 0.02),
                rng.uniform(-0.01, 0.01),
            ]);
        }
        // 0.2 mm outside the side faces (w = 0, 1), the bottom and top faces (v = 0, 1)
        // and their edges, pushed out along the parametric directions.
        for (u, vv, w) in [
            (0.6, 0.5, 1.0),
            (0.55, 0.5, 0.0),
            (0.58, 1.0, 0.5),
            (0.62, 0.0, 0.5),
            (0.6, 1.0, 1.0),
            (0.57, 0.0, 0.0),
        ] {
            let l = local(&v, &[u, vv, w]);
            let mut x = l.p;
            for (k, t) in [(1, vv), (2, w)] {
                if t == 0.0 || t == 1.0 {
                    let d = l.j.column(k).normalize() * if t == 1.0 { 2e-4 } else { -2e-4 };
                    x += d;
                }
            }
            p.extend([x[0], x[1], x[2]]);
        }
        p
    }

    #[test]
    fn the_baseline_gives_the_points_back() {
        // Round trip: embed, then map the baseline's control points: every point within
        // 1e-9 m of where it was (inside and outside the volume).
        let v = load_volume(&baseline_path()).unwrap();
        let pts = cloud();
        let e = embed(&v, &pts, 0.01).unwrap();
        assert!(
            e.distance[..40].iter().all(|&d| d < 1e-9),
            "{:?}",
            &e.distance[..40]
        );
        assert!(
            e.distance[40..].iter().any(|&d| d > 1e-5),
            "corners are outside"
        );
        let m = embedding_matrix(&v, &e);
        let mut x = vec![0.0; pts.len()];
        m.apply(v.control_points(), 3, &mut x);
        let worst = x
            .iter()
            .zip(&pts)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-9, "round trip error {worst:e} m");
    }

    #[test]
    fn an_affine_motion_of_the_volume_moves_the_points_affinely() {
        // C' = A C + b maps every point (inside or outside) to A X + b exactly, since the
        // B-spline basis and its extension reproduce affine functions.
        let v = load_volume(&baseline_path()).unwrap();
        let pts = cloud();
        let e = embed(&v, &pts, 0.01).unwrap();
        let m = embedding_matrix(&v, &e);
        let a = [[1.1, 0.02, 0.0], [0.0, 0.9, 0.05], [0.01, 0.0, 1.3]];
        let b = [0.01, -0.02, 0.003];
        let aff = |x: &[f64]| -> [f64; 3] {
            [0, 1, 2].map(|i| (0..3).map(|j| a[i][j] * x[j]).sum::<f64>() + b[i])
        };
        let c: Vec<f64> = v.control_points().chunks(3).flat_map(aff).collect();
        let mut x = vec![0.0; pts.len()];
        m.apply(&c, 3, &mut x);
        let want: Vec<f64> = pts.chunks(3).flat_map(aff).collect();
        let worst = x
            .iter()
            .zip(&want)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-9, "affine reproduction error {worst:e} m");
    }

    #[test]
    fn derivatives_and_errors() {
        let v = load_volume(&baseline_path()).unwrap();
        let reg = crate::registry();
        let attrs = Attrs::new()
            .with("volume", Attr::Str(baseline_path().display().to_string()))
            .with("points", Attr::Floats(cloud()[..30].to_vec()));
        let op = reg.build(NAME, &attrs).unwrap();
        let rep = check_operator(op, &[control_points(&v)], &CheckOptions::default()).unwrap();
        assert!(rep.fd_error < 1e-7, "{rep}");
        assert!(rep.dot_error.unwrap() < 1e-12, "{rep}");
        let far = Attrs::new()
            .with("volume", Attr::Str(baseline_path().display().to_string()))
            .with("points", Attr::Floats(vec![0.0, 0.0, 0.0, 0.0, 0.5, 0.0]));
        let e = reg.build(NAME, &far).unwrap_err().to_string();
        assert!(
            e.contains("point 1") && e.contains("from the volume"),
            "{e}"
        );
        let odd = Attrs::new()
            .with("volume", Attr::Str(baseline_path().display().to_string()))
            .with("points", Attr::Floats(vec![0.0, 0.0]));
        let e = reg.build(NAME, &odd).unwrap_err().to_string();
        assert!(e.contains("triples"), "{e}");
    }
}
