//! Free-form deformation (FFD): an enclosing B-spline volume, the *block*, whose control
//! points are the design handles; the body's control points are embedded in it by their
//! parametric coordinates, so that the deformed body control points are
//! `C_body = E C_block`, a fixed sparse linear map (`E` holds the block's basis at the
//! embedded coordinates).
//!
//! The block spans an axis-aligned box `[lo, hi]` with its control points at the Greville
//! abscissae of its bases mapped linearly onto the box. B-splines have linear precision,
//! so the undeformed block is the identity map `X(s) = lo + s (hi - lo)`, and the
//! embedding is exact and closed-form: `s = (X - lo) / (hi - lo)`. Construction checks
//! that `E C_block0` reproduces the body's control points (to 1e-12 of the box size).
//!
//! `geometry.ffd_block` returns the block's initial control points; `geometry.ffd` maps
//! block control points to body control points (vjp `C̄_block = Eᵀ C̄_body`).

use super::bspline::{BSpline, Basis, MAX_COUNT};
use super::error::{GeoResult, GeometryError};
use super::linear::{Constant, LinearMap};
use super::sparse::BasisMatrix;
use super::{cp_shape, volume_attr, volume_spec};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, Attrs, OpError, OpInfo, Operator, Registry, Shape, Tensor,
};
use std::sync::Arc;

/// A free-form deformation block with the body it deforms embedded in it.
#[derive(Clone, Debug)]
pub struct FfdBlock {
    block: BSpline,
    lo: [f64; 3],
    hi: [f64; 3],
    embedding: BasisMatrix,
    params: Vec<f64>,
}

impl FfdBlock {
    /// A block with `bases` (one per direction x, y, z) over the box `[lo, hi]`, embedding
    /// `points` (row-major, three coordinates each; all inside the box).
    pub fn new(bases: [Basis; 3], lo: [f64; 3], hi: [f64; 3], points: &[f64]) -> GeoResult<Self> {
        for a in 0..3 {
            if hi[a].partial_cmp(&lo[a]) != Some(std::cmp::Ordering::Greater)
                || !lo[a].is_finite()
                || !hi[a].is_finite()
            {
                return Err(GeometryError::invalid(format!(
                    "the FFD box is empty along axis {a}: [{}, {}]",
                    lo[a], hi[a]
                )));
            }
        }
        let n = bases
            .iter()
            .try_fold(1usize, |n, b| n.checked_mul(b.count()))
            .unwrap_or(usize::MAX);
        if n > MAX_COUNT {
            return Err(GeometryError::invalid(format!(
                "an FFD block of {:?} control points is larger than the supported {MAX_COUNT}",
                bases.iter().map(Basis::count).collect::<Vec<_>>()
            )));
        }
        let g: Vec<Vec<f64>> = bases.iter().map(Basis::greville).collect();
        let mut cp = Vec::with_capacity(g[0].len() * g[1].len() * g[2].len() * 3);
        for &a in &g[0] {
            for &b in &g[1] {
                for &c in &g[2] {
                    cp.extend([
                        lo[0] + a * (hi[0] - lo[0]),
                        lo[1] + b * (hi[1] - lo[1]),
                        lo[2] + c * (hi[2] - lo[2]),
                    ]);
                }
            }
        }
        let block = BSpline::new(bases.to_vec(), 3, cp)?;
        let size = (0..3).map(|a| (hi[a] - lo[a]).powi(2)).sum::<f64>().sqrt();
        let tol = 1e-12 * size;
        let mut params = Vec::with_capacity(points.len());
        for (i, p) in points.chunks_exact(3).enumerate() {
            for a in 0..3 {
                if p[a] < lo[a] - tol || p[a] > hi[a] + tol {
                    return Err(GeometryError::invalid(format!(
                        "point {i} ({}, {}, {}) lies outside the FFD box along axis {a}",
                        p[0], p[1], p[2]
                    )));
                }
                params.push(((p[a] - lo[a]) / (hi[a] - lo[a])).clamp(0.0, 1.0));
            }
        }
        let embedding = block.basis_matrix(&params, &[0, 0, 0])?;
        let ffd = FfdBlock {
            block,
            lo,
            hi,
            embedding,
            params,
        };
        let back = ffd.deform(ffd.block.control_points());
        let err = back
            .iter()
            .zip(points)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        if err > tol {
            return Err(GeometryError::numerical(format!(
                "the undeformed FFD block moves the embedded points by {err:e} (more than {tol:e})"
            )));
        }
        Ok(ffd)
    }

    /// A block with uniform clamped bases of `counts` and `degrees` around the control
    /// points of `body` (their bounding box; an empty extent is widened by 1e-3 of the
    /// box diagonal).
    pub fn around(body: &BSpline, counts: [usize; 3], degrees: [usize; 3]) -> GeoResult<Self> {
        let b = body.control_bounds();
        if b.len() != 3 {
            return Err(GeometryError::invalid("FFD needs control points in 3D"));
        }
        let diag = b.iter().map(|(l, h)| (h - l).powi(2)).sum::<f64>().sqrt();
        let mut lo = [0.0; 3];
        let mut hi = [0.0; 3];
        for a in 0..3 {
            let pad = if b[a].1 - b[a].0 > 1e-9 * diag {
                0.0
            } else {
                1e-3 * diag.max(1e-300)
            };
            lo[a] = b[a].0 - pad;
            hi[a] = b[a].1 + pad;
        }
        let bases = [
            Basis::uniform(degrees[0], counts[0])?,
            Basis::uniform(degrees[1], counts[1])?,
            Basis::uniform(degrees[2], counts[2])?,
        ];
        FfdBlock::new(bases, lo, hi, body.control_points())
    }

    /// The block volume (with its initial control points).
    pub fn block(&self) -> &BSpline {
        &self.block
    }

    /// The initial block control points.
    pub fn control_points(&self) -> &[f64] {
        self.block.control_points()
    }

    /// The box.
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        (self.lo, self.hi)
    }

    /// The embedding map `E` (embedded points x block control points).
    pub fn embedding(&self) -> &BasisMatrix {
        &self.embedding
    }

    /// The parametric coordinates of the embedded points in the block.
    pub fn params(&self) -> &[f64] {
        &self.params
    }

    /// The embedded points for block control points `block_cp`.
    pub fn deform(&self, block_cp: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.embedding.rows() * 3];
        self.embedding.apply(block_cp, 3, &mut out);
        out
    }
}

/// The `counts` and `degrees` attributes of the FFD operators.
fn block_of(op: &str, a: &Attrs) -> Result<(Arc<BSpline>, FfdBlock), OpError> {
    let v = volume_attr(op, a)?;
    let three = |name: &str| -> Result<[usize; 3], OpError> {
        let x = a.ints(op, name)?;
        if x.len() != 3 || x.iter().any(|&k| k < 0) {
            return Err(OpError::invalid(
                op,
                format!("`{name}` must be three non-negative integers, got {x:?}"),
            ));
        }
        Ok([x[0] as usize, x[1] as usize, x[2] as usize])
    };
    let block = FfdBlock::around(&v, three("counts")?, three("degrees")?).map_err(|e| e.at(op))?;
    Ok((v, block))
}

fn block_specs() -> Vec<AttrSpec> {
    vec![
        volume_spec(),
        AttrSpec::optional("counts", AttrKind::Ints, Attr::Ints(vec![2, 2, 2])),
        AttrSpec::optional("degrees", AttrKind::Ints, Attr::Ints(vec![1, 1, 1])),
    ]
}

pub(crate) fn register(r: &mut Registry) {
    r.register(OpInfo::new(
        "geometry.ffd_block",
        "the initial control points [n_x, n_y, n_z, 3] of an FFD block around a volume's control points",
        Arity::Fixed(vec![]),
        block_specs(),
        |a| {
            let op = "geometry.ffd_block";
            let (_, b) = block_of(op, a)?;
            let t = Tensor::new(cp_shape(b.block()), b.control_points().to_vec())
                .map_err(|e| OpError::invalid(op, e.to_string()))?;
            Ok(Arc::new(Constant::new(op, t)) as Arc<dyn Operator>)
        },
    ))
    .expect("geometry names are unique");
    r.register(OpInfo::new(
        "geometry.ffd",
        "body control points [n_u, n_v, n_w, 3] deformed by FFD block control points [n_x, n_y, n_z, 3]",
        Arity::Fixed(vec!["block"]),
        block_specs(),
        |a| {
            let op = "geometry.ffd";
            let (v, b) = block_of(op, a)?;
            let input: Shape = cp_shape(b.block());
            Ok(Arc::new(LinearMap::new(
                op,
                Arc::new(b.embedding().clone()),
                3,
                input,
                cp_shape(&v),
            )?) as Arc<dyn Operator>)
        },
    ))
    .expect("geometry names are unique");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{baseline_path, load_volume};
    use eel_runtime::check::Rng;
    use eel_runtime::{CheckOptions, Graph, check_operator};

    #[test]
    fn the_undeformed_block_reproduces_the_body() {
        let v = load_volume(&baseline_path()).unwrap();
        for (counts, degrees) in [
            ([2, 2, 2], [1, 1, 1]),
            ([5, 7, 4], [2, 3, 1]),
            ([4, 4, 4], [3, 3, 3]),
        ] {
            let b = FfdBlock::around(&v, counts, degrees).unwrap();
            let back = b.deform(b.control_points());
            let err = back
                .iter()
                .zip(v.control_points())
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(err < 1e-15, "{counts:?} {degrees:?}: {err:e}");
        }
    }

    #[test]
    fn moving_a_block_control_point_moves_the_body_smoothly() {
        let v = load_volume(&baseline_path()).unwrap();
        let b = FfdBlock::around(&v, [3, 3, 3], [2, 2, 2]).unwrap();
        let mut cp = b.control_points().to_vec();
        // The middle control point of the top layer moved up by 1 cm.
        let mid = (3 + 2) * 3 + 1; // (i, j, k) = (1, 2, 1)
        cp[3 * mid + 1] += 0.01;
        let moved = b.deform(&cp);
        // Only y changes, by at most 1 cm, and most where the block's basis peaks.
        let mut max_dy: f64 = 0.0;
        for (p, q) in moved.chunks(3).zip(v.control_points().chunks(3)) {
            assert!((p[0] - q[0]).abs() < 1e-15 && (p[2] - q[2]).abs() < 1e-15);
            let dy = p[1] - q[1];
            assert!((-1e-15..=0.01 + 1e-15).contains(&dy));
            max_dy = max_dy.max(dy);
        }
        assert!(max_dy > 0.002, "{max_dy}");
    }

    #[test]
    fn ffd_operators_and_derivatives() {
        let r = crate::registry();
        let a = Attrs::new()
            .with("volume", Attr::Str(baseline_path().display().to_string()))
            .with("counts", Attr::Ints(vec![2, 3, 2]))
            .with("degrees", Attr::Ints(vec![1, 2, 1]));
        let block = r.build("geometry.ffd_block", &a).unwrap();
        let ffd = r.build("geometry.ffd", &a).unwrap();
        let mut g = Graph::new();
        let b0 = g.apply(block, &[]).unwrap()[0];
        let d = g.input("d", [2, 3, 2, 3]).unwrap();
        let bc = g.add(b0, d).unwrap();
        let body = g.apply(ffd.clone(), &[bc]).unwrap()[0];
        g.output("body", body).unwrap();
        let prog = g.compile().unwrap();
        let out = prog
            .evaluator()
            .eval(&[Tensor::zeros([2, 3, 2, 3])])
            .unwrap();
        let v = load_volume(&baseline_path()).unwrap();
        let err = out[0]
            .data()
            .iter()
            .zip(v.control_points())
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(err < 1e-15);
        let mut rng = Rng::new(3);
        let x = rng.tensor([2, 3, 2, 3], -0.1, 0.1);
        let rep = check_operator(ffd, &[x], &CheckOptions::default()).unwrap();
        eprintln!("{rep}");
        rep.verify_both_modes(1e-8, 1e-13).unwrap();
        let e = r
            .build(
                "geometry.ffd",
                &a.clone().with("counts", Attr::Ints(vec![2, 2])),
            )
            .unwrap_err();
        assert!(e.to_string().contains("`counts` must be three"), "{e}");
        let e = r
            .build("geometry.ffd", &a.with("counts", Attr::Ints(vec![2, 3, 1])))
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "geometry.ffd: a basis of degree 1 needs at least 2 functions, got 1"
        );
    }
}
