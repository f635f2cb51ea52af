//! The sectional parameterization of the FFD block (PHYSICS.md §1, paper sec. III.A) and
//! the geometry parameterization solve for the height and length targets.
//!
//! **Block.** An FFD block around the body's control points, `[x_min, x_max] x [-Y, Y] x
//! [-Z, Z]` with `Y = max |y|`, `Z = max |z|` (symmetric about the planes `y = 0` and
//! `z = 0`), with `stations` control points along x (degree `station_degree`), `rows`
//! along the height y (degree `row_degree`, `rows` odd) and exactly four *sections*
//! normal to the width z, degree 1, at `z = -Z, -t/2, t/2, Z` (`t` = `centerline`). The two
//! inner sections enclose the center line; their control points never move in z, so the
//! center-line thickness is fixed. The block's z knots sit at the normalized section
//! positions, so the undeformed block is the identity (see [`super::ffd`]).
//!
//! **Design.** With `q = (s_L, s_H, w_1 .. w_n)`, a block control point at `(x, y, z)`
//! moves to
//!
//! ```text
//! x' = x_c + (1 + s_L) (x - x_c)        (x_c: middle of the block)
//! y' = (1 + s_H) y
//! z' = (1 + w_m(j)) z   in the outer sections (z = ±Z), z' = z in the inner ones,
//! ```
//!
//! where row `j` of `rows = 2n - 1` (0 at the bottom) carries the width variable
//! `m(j) = min(j, rows - 1 - j)` counted from the top and the bottom toward the middle:
//! `w_1` is the top (and bottom) row, `w_n` the middle row — double symmetry, top/bottom by
//! the shared variable and left/right by scaling about `z = 0`. `w` is the fractional
//! change of that row's outer width (`-0.4 .. 1.0` in the paper). The body control points
//! are `C(q) = E C_block(q) = C_0 + sum_j q_j A_j`, affine in `q` (each `A_j` moves one
//! coordinate only).
//!
//! **Parameterization solve.** The stretches `s = (s_L, s_H)` meet a length target `L*`
//! and a height target `H*`: `R(s; w, L*, H*) = (|D_L(q)| - L*, |D_H(q)| - H*) = 0`, where
//! `D_L` is the difference of the nose and tail tip points (the points of largest and
//! smallest x on the end faces of the baseline) and `D_H` that of the top and bottom
//! points (`v = 1` and `v = 0` on the mid-width line, at the station `x = measure_at`).
//! Each `D_k(q) = D_k0 + sum_j q_j g_kj` is affine in `q`, so Newton's method with the
//! exact Jacobian `∂R_k/∂q_j = D̂_k · g_kj` converges in a few steps (from the exact
//! solution for axis-aligned measures). The width `|D_W|` between the `w = 0` and `w = 1`
//! faces at the same station is reported too.
//!
//! **Derivatives** (implicit function theorem): `J_ss ds = -J_sw dw + (dL*, dH*)`, so
//! `ds/dw = -J_ss⁻¹ J_sw` and `ds/d(L*, H*) = J_ss⁻¹`; every output is affine (control
//! points, block, stretches) or a norm of an affine function (dimensions) of `q`. The
//! saved state is `dq/dx` (x = width, height, length) and `∂dims/∂q` at the solution.

use super::bspline::{BSpline, Basis};
use super::error::{GeoResult, GeometryError};
use super::ffd::FfdBlock;
use super::linear::LinearMap;
use super::mesh::u_at_x;
use super::{count_attr, volume_attr, volume_spec};
use eel_runtime::operator::{
    DerivArgs, InputCotangents, OutputTangents, Saved, Uses, expect_arity,
};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, OpError, OpInfo, Operator, Registry, Shape, Tensor,
};
use nalgebra::{Matrix2, Vector2, Vector3};
use std::fmt;
use std::sync::Arc;

/// The configuration of the sectional parameterization.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SectionalOptions {
    /// Control points along the height (odd: `2 n - 1` for `n` width variables).
    pub rows: usize,
    /// Degree along the height.
    pub row_degree: usize,
    /// Control points along the body.
    pub stations: usize,
    /// Degree along the body.
    pub station_degree: usize,
    /// Width of the inner sections (the center-line thickness), m.
    pub centerline: f64,
    /// Station (x, m) where the height and the width are measured.
    pub measure_at: f64,
}

impl Default for SectionalOptions {
    fn default() -> Self {
        SectionalOptions {
            rows: 7,
            row_degree: 2,
            stations: 2,
            station_degree: 1,
            centerline: 0.006,
            measure_at: 0.0,
        }
    }
}

/// The index of `s_L`, `s_H` and the first width variable in `q`.
const S_LENGTH: usize = 0;
const S_HEIGHT: usize = 1;
const WIDTH0: usize = 2;

/// One column `∂C/∂q_j`: every point moves along `axis` only, by `values[p]`.
#[derive(Clone, Debug)]
struct Column {
    axis: usize,
    values: Vec<f64>,
}

/// The difference of two body points, `D(q) = d0 + sum_j q_j g_j`.
#[derive(Clone, Debug)]
struct Measure {
    /// The two points' parametric coordinates.
    points: [[f64; 3]; 2],
    d0: Vector3<f64>,
    g: Vec<Vector3<f64>>,
}

impl Measure {
    fn at(&self, q: &[f64]) -> Vector3<f64> {
        let mut d = self.d0;
        for (g, &x) in self.g.iter().zip(q) {
            d += g * x;
        }
        d
    }
}

/// The dimensions measured: length, height and width.
pub const DIMENSIONS: [&str; 3] = ["length", "height", "width"];

/// The sectional FFD of one body.
pub struct SectionalFfd {
    ffd: FfdBlock,
    opts: SectionalOptions,
    n_width: usize,
    body0: Vec<f64>,
    body_cols: Vec<Column>,
    block_cols: Vec<Column>,
    measures: [Measure; 3],
    z_outer: f64,
    body_counts: Vec<usize>,
}

impl fmt::Debug for SectionalFfd {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SectionalFfd")
            .field("opts", &self.opts)
            .field("n_width", &self.n_width)
            .finish()
    }
}

/// A solved design: `q` and the derivatives of the operator's outputs.
#[derive(Clone, Debug)]
pub struct Solution {
    /// `(s_L, s_H, w_1 .. w_n)`.
    pub q: Vec<f64>,
    /// `dq/dx` row-major (`q` rows, `x = (w_1 .. w_n, H*, L*)` columns).
    pub dq_dx: Vec<f64>,
    /// `∂(length, height, width)/∂q` row-major (3 rows).
    pub ddims_dq: Vec<f64>,
    /// Newton iterations taken.
    pub iterations: usize,
}

impl SectionalFfd {
    /// The parameterization of `body` (a volume with three coordinates).
    pub fn new(body: &BSpline, opts: &SectionalOptions) -> GeoResult<Self> {
        if body.param_dims() != 3 || body.dim() != 3 {
            return Err(GeometryError::invalid("the body must be a volume in 3D"));
        }
        if opts.rows < 3 || opts.rows % 2 == 0 {
            return Err(GeometryError::invalid(format!(
                "`rows` must be odd and at least 3 (2 n - 1 for n width variables), got {}",
                opts.rows
            )));
        }
        let b = body.control_bounds();
        let ymax = b[1].0.abs().max(b[1].1.abs());
        let zmax = b[2].0.abs().max(b[2].1.abs());
        let half = 0.5 * opts.centerline;
        if !(half > 0.0 && half < zmax) {
            return Err(GeometryError::invalid(format!(
                "`centerline` must lie in (0, {}) (twice the largest |z|), got {}",
                2.0 * zmax,
                opts.centerline
            )));
        }
        let a = (zmax - half) / (2.0 * zmax);
        let zb = Basis::new(1, vec![0.0, 0.0, a, 1.0 - a, 1.0, 1.0])?;
        let bases = [
            Basis::uniform(opts.station_degree, opts.stations)?,
            Basis::uniform(opts.row_degree, opts.rows)?,
            zb,
        ];
        let lo = [b[0].0, -ymax, -zmax];
        let hi = [b[0].1, ymax, zmax];
        let ffd = FfdBlock::new(bases, lo, hi, body.control_points())?;
        let n_width = opts.rows.div_ceil(2);
        let xc = 0.5 * (lo[0] + hi[0]);
        // Columns of the block: d(block)/dq_j.
        let counts = ffd.block().counts();
        let block0 = ffd.control_points();
        let nb = block0.len() / 3;
        let mut block_cols = vec![
            Column {
                axis: 0,
                values: (0..nb).map(|p| block0[3 * p] - xc).collect(),
            },
            Column {
                axis: 1,
                values: (0..nb).map(|p| block0[3 * p + 1]).collect(),
            },
        ];
        for m in 0..n_width {
            let values = (0..nb)
                .map(|p| {
                    let j = (p / counts[2]) % counts[1];
                    let k = p % counts[2];
                    let var = j.min(opts.rows - 1 - j);
                    if (k == 0 || k == 3) && var == m {
                        block0[3 * p + 2]
                    } else {
                        0.0
                    }
                })
                .collect();
            block_cols.push(Column { axis: 2, values });
        }
        let e = ffd.embedding();
        let body_cols: Vec<Column> = block_cols
            .iter()
            .map(|c| {
                let mut v = vec![0.0; e.rows()];
                e.apply(&c.values, 1, &mut v);
                Column {
                    axis: c.axis,
                    values: v,
                }
            })
            .collect();
        let body0 = ffd.deform(block0);
        let zero = BSpline::new(body.bases().to_vec(), 3, body0.clone())?;
        // The measured points, located on the undeformed body.
        let extreme = |u: f64, sign: f64| -> [f64; 3] {
            let n = 64;
            let mut best = (f64::NEG_INFINITY, [u, 0.5, 0.5]);
            for i in 0..=n {
                for k in 0..=n {
                    let t = [u, i as f64 / n as f64, k as f64 / n as f64];
                    let x = sign * zero.evaluate(&t)[0];
                    if x > best.0 {
                        best = (x, t);
                    }
                }
            }
            best.1
        };
        let x = opts.measure_at;
        let station = |v: f64, w: f64| -> GeoResult<[f64; 3]> {
            let u = u_at_x(&zero, v, w, x);
            if u == 0.0 || u == 1.0 {
                return Err(GeometryError::invalid(format!(
                    "`measure_at` = {x} does not cut the body's line (v, w) = ({v}, {w})"
                )));
            }
            Ok([u, v, w])
        };
        let pairs = [
            [extreme(1.0, 1.0), extreme(0.0, -1.0)],
            [station(1.0, 0.5)?, station(0.0, 0.5)?],
            [station(0.5, 1.0)?, station(0.5, 0.0)?],
        ];
        let make = |points: [[f64; 3]; 2]| -> GeoResult<Measure> {
            let rows = zero.basis_matrix(&[points[0], points[1]].concat(), &[0, 0, 0])?;
            let diff = |vals: &[f64], width: usize, c: usize| -> f64 {
                let (ca, wa) = rows.row(0);
                let (cb, wb) = rows.row(1);
                let s: f64 = ca
                    .iter()
                    .zip(wa)
                    .map(|(&i, &w)| w * vals[i as usize * width + c])
                    .sum();
                let t: f64 = cb
                    .iter()
                    .zip(wb)
                    .map(|(&i, &w)| w * vals[i as usize * width + c])
                    .sum();
                s - t
            };
            let d0 = Vector3::new(diff(&body0, 3, 0), diff(&body0, 3, 1), diff(&body0, 3, 2));
            let g = body_cols
                .iter()
                .map(|c| {
                    let mut v = Vector3::zeros();
                    v[c.axis] = diff(&c.values, 1, 0);
                    v
                })
                .collect();
            Ok(Measure { points, d0, g })
        };
        let measures = [make(pairs[0])?, make(pairs[1])?, make(pairs[2])?];
        Ok(SectionalFfd {
            ffd,
            opts: *opts,
            n_width,
            body0,
            body_cols,
            block_cols,
            measures,
            z_outer: zmax,
            body_counts: body.counts(),
        })
    }

    /// The number of width variables.
    pub fn n_width(&self) -> usize {
        self.n_width
    }

    /// The FFD block (undeformed).
    pub fn ffd(&self) -> &FfdBlock {
        &self.ffd
    }

    /// The options.
    pub fn options(&self) -> &SectionalOptions {
        &self.opts
    }

    /// Length, height and width of the undeformed body.
    pub fn baseline_dimensions(&self) -> [f64; 3] {
        self.dimensions(&vec![0.0; WIDTH0 + self.n_width])
    }

    /// The parametric coordinates of the measured point pairs (length: nose, tail tip;
    /// height: top, bottom; width: z > 0, z < 0).
    pub fn measure_points(&self) -> [[[f64; 3]; 2]; 3] {
        [
            self.measures[0].points,
            self.measures[1].points,
            self.measures[2].points,
        ]
    }

    /// Length, height and width at `q`.
    pub fn dimensions(&self, q: &[f64]) -> [f64; 3] {
        [
            self.measures[0].at(q).norm(),
            self.measures[1].at(q).norm(),
            self.measures[2].at(q).norm(),
        ]
    }

    fn apply(base: &[f64], cols: &[Column], q: &[f64], out: &mut [f64]) {
        out.copy_from_slice(base);
        for (c, &x) in cols.iter().zip(q) {
            if x != 0.0 {
                for (p, &v) in c.values.iter().enumerate() {
                    out[3 * p + c.axis] += x * v;
                }
            }
        }
    }

    fn apply_tangent(cols: &[Column], dq: &[f64], out: &mut [f64]) {
        out.fill(0.0);
        for (c, &x) in cols.iter().zip(dq) {
            for (p, &v) in c.values.iter().enumerate() {
                out[3 * p + c.axis] += x * v;
            }
        }
    }

    fn adjoint(cols: &[Column], cbar: &[f64], qbar: &mut [f64]) {
        for (c, qb) in cols.iter().zip(qbar.iter_mut()) {
            *qb += c
                .values
                .iter()
                .enumerate()
                .map(|(p, &v)| v * cbar[3 * p + c.axis])
                .sum::<f64>();
        }
    }

    /// Body control points at `q` into `out` (`n_u n_v n_w 3`).
    pub fn body_control_points(&self, q: &[f64], out: &mut [f64]) {
        Self::apply(&self.body0, &self.body_cols, q, out);
    }

    /// FFD block control points at `q` into `out`.
    pub fn block_control_points(&self, q: &[f64], out: &mut [f64]) {
        Self::apply(self.ffd.control_points(), &self.block_cols, q, out);
    }

    /// Solves for the stretches meeting `height` and `length` with the width variables
    /// `width`.
    pub fn solve(&self, width: &[f64], height: f64, length: f64) -> GeoResult<Solution> {
        let n = self.n_width;
        if width.len() != n {
            return Err(GeometryError::invalid(format!(
                "{} width variables given, the block has {n}",
                width.len()
            )));
        }
        let inner = 0.5 * self.opts.centerline / self.z_outer;
        for (m, &w) in width.iter().enumerate() {
            if !w.is_finite() || 1.0 + w <= inner {
                return Err(GeometryError::invalid(format!(
                    "width variable {} = {w} moves the outer section inside the center-line section (it must exceed {})",
                    m + 1,
                    inner - 1.0
                )));
            }
        }
        if !(height > 0.0 && height.is_finite() && length > 0.0 && length.is_finite()) {
            return Err(GeometryError::invalid(format!(
                "the height and length targets must be positive, got {height} and {length}"
            )));
        }
        let mut q = vec![0.0; WIDTH0 + n];
        q[WIDTH0..].copy_from_slice(width);
        let base = self.dimensions(&q);
        q[S_LENGTH] = length / base[0] - 1.0;
        q[S_HEIGHT] = height / base[1] - 1.0;
        let target = [length, height];
        let jac = |q: &[f64]| -> (Vector2<f64>, Matrix2<f64>, [Vector3<f64>; 2]) {
            let d = [self.measures[0].at(q), self.measures[1].at(q)];
            let r = Vector2::new(d[0].norm() - target[0], d[1].norm() - target[1]);
            let u = [d[0] / d[0].norm(), d[1] / d[1].norm()];
            let j = Matrix2::new(
                u[0].dot(&self.measures[0].g[S_LENGTH]),
                u[0].dot(&self.measures[0].g[S_HEIGHT]),
                u[1].dot(&self.measures[1].g[S_LENGTH]),
                u[1].dot(&self.measures[1].g[S_HEIGHT]),
            );
            (r, j, u)
        };
        let mut iterations = 0;
        loop {
            let (r, j, _) = jac(&q);
            if r[0].abs() <= 4.0 * f64::EPSILON * length
                && r[1].abs() <= 4.0 * f64::EPSILON * height
            {
                break;
            }
            if iterations == 30 {
                return Err(GeometryError::numerical(format!(
                    "the parameterization solve did not converge (residuals {:e} m, {:e} m)",
                    r[0], r[1]
                )));
            }
            let Some(ji) = j.try_inverse() else {
                return Err(GeometryError::numerical(
                    "the parameterization solve has a singular Jacobian",
                ));
            };
            let step = -(ji * r);
            q[S_LENGTH] += step[0];
            q[S_HEIGHT] += step[1];
            iterations += 1;
            if step.amax() <= 1e-16 {
                break;
            }
        }
        if !(1.0 + q[S_LENGTH] > 0.0 && 1.0 + q[S_HEIGHT] > 0.0) {
            return Err(GeometryError::numerical(format!(
                "the targets need non-positive stretch factors (1 + s = {}, {})",
                1.0 + q[S_LENGTH],
                1.0 + q[S_HEIGHT]
            )));
        }
        // Derivatives at the solution.
        let (_, j, u) = jac(&q);
        let ji = j
            .try_inverse()
            .ok_or_else(|| GeometryError::numerical("singular parameterization Jacobian"))?;
        let nq = WIDTH0 + n;
        let nx = n + 2;
        let mut dq_dx = vec![0.0; nq * nx];
        for m in 0..n {
            let jsw = Vector2::new(
                u[0].dot(&self.measures[0].g[WIDTH0 + m]),
                u[1].dot(&self.measures[1].g[WIDTH0 + m]),
            );
            let ds = -(ji * jsw);
            dq_dx[S_LENGTH * nx + m] = ds[0];
            dq_dx[S_HEIGHT * nx + m] = ds[1];
            dq_dx[(WIDTH0 + m) * nx + m] = 1.0;
        }
        // x = (.., H*, L*): ds/dT = J⁻¹ with T = (L*, H*).
        let (ih, il) = (n, n + 1);
        dq_dx[S_LENGTH * nx + il] = ji[(0, 0)];
        dq_dx[S_HEIGHT * nx + il] = ji[(1, 0)];
        dq_dx[S_LENGTH * nx + ih] = ji[(0, 1)];
        dq_dx[S_HEIGHT * nx + ih] = ji[(1, 1)];
        let mut ddims_dq = vec![0.0; 3 * nq];
        for (k, m) in self.measures.iter().enumerate() {
            let d = m.at(&q);
            let dh = d / d.norm();
            for jq in 0..nq {
                ddims_dq[k * nq + jq] = dh.dot(&m.g[jq]);
            }
        }
        Ok(Solution {
            q,
            dq_dx,
            ddims_dq,
            iterations,
        })
    }
}

const NAME: &str = "geometry.sectional_ffd";

/// The `geometry.sectional_ffd` operator: `(width [n], height, length)` to
/// `(control_points [n_u, n_v, n_w, 3], ffd [n_x, n_y, 4, 3], stretch [2], dimensions [3])`.
#[derive(Debug)]
pub struct SectionalOp {
    model: Arc<SectionalFfd>,
    outputs: Vec<Shape>,
}

impl SectionalOp {
    /// The operator of a sectional parameterization.
    pub fn new(model: Arc<SectionalFfd>) -> Self {
        let mut body = model.body_counts.clone();
        body.push(3);
        let mut block = model.ffd.block().counts();
        block.push(3);
        SectionalOp {
            model,
            outputs: vec![
                Shape::from(body),
                Shape::from(block),
                Shape::new(&[2]),
                Shape::new(&[3]),
            ],
        }
    }
}

impl Operator for SectionalOp {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(NAME, inputs, 3)?;
        let n = self.model.n_width;
        if inputs[0].dims() != [n] {
            return Err(OpError::shape(
                NAME,
                inputs,
                format!("the width variables must have shape [{n}]"),
            ));
        }
        if inputs[1].numel() != 1 || inputs[2].numel() != 1 {
            return Err(OpError::shape(
                NAME,
                inputs,
                "the height and the length must be scalars",
            ));
        }
        Ok(self.outputs.clone())
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let m = &self.model;
        let sol = m
            .solve(inputs[0].data(), inputs[1].data()[0], inputs[2].data()[0])
            .map_err(|e| e.at(NAME))?;
        m.body_control_points(&sol.q, outputs[0].data_mut());
        m.block_control_points(&sol.q, outputs[1].data_mut());
        outputs[2]
            .data_mut()
            .copy_from_slice(&sol.q[S_LENGTH..WIDTH0]);
        outputs[3].data_mut().copy_from_slice(&m.dimensions(&sol.q));
        Ok(save.then(|| Box::new(sol) as Box<dyn std::any::Any + Send + Sync>))
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cotangents: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let sol = args.saved::<Solution>()?;
        let m = &self.model;
        let nq = sol.q.len();
        let mut qbar = vec![0.0; nq];
        SectionalFfd::adjoint(&m.body_cols, cotangents[0].data(), &mut qbar);
        SectionalFfd::adjoint(&m.block_cols, cotangents[1].data(), &mut qbar);
        qbar[S_LENGTH] += cotangents[2].data()[0];
        qbar[S_HEIGHT] += cotangents[2].data()[1];
        let db = cotangents[3].data();
        for (j, qb) in qbar.iter_mut().enumerate() {
            *qb += (0..3)
                .map(|k| sol.ddims_dq[k * nq + j] * db[k])
                .sum::<f64>();
        }
        let nx = m.n_width + 2;
        let xbar: Vec<f64> = (0..nx)
            .map(|c| (0..nq).map(|r| sol.dq_dx[r * nx + c] * qbar[r]).sum())
            .collect();
        let n = m.n_width;
        let mut out = InputCotangents::new();
        out.push(wanted[0].then(|| {
            let mut t = args.uninit(args.input_shape(0));
            t.data_mut().copy_from_slice(&xbar[..n]);
            t
        }));
        for (i, x) in [(1, xbar[n]), (2, xbar[n + 1])] {
            out.push(wanted[i].then(|| {
                let mut t = args.uninit(args.input_shape(i));
                t.data_mut()[0] = x;
                t
            }));
        }
        Ok(out)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tangents: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let sol = args.saved::<Solution>()?;
        let m = &self.model;
        let n = m.n_width;
        let nx = n + 2;
        let mut dx = vec![0.0; nx];
        if let Some(t) = tangents[0] {
            dx[..n].copy_from_slice(t.data());
        }
        if let Some(t) = tangents[1] {
            dx[n] = t.data()[0];
        }
        if let Some(t) = tangents[2] {
            dx[n + 1] = t.data()[0];
        }
        let nq = sol.q.len();
        let dq: Vec<f64> = (0..nq)
            .map(|r| (0..nx).map(|c| sol.dq_dx[r * nx + c] * dx[c]).sum())
            .collect();
        let mut body = args.uninit(&self.outputs[0]);
        SectionalFfd::apply_tangent(&m.body_cols, &dq, body.data_mut());
        let mut block = args.uninit(&self.outputs[1]);
        SectionalFfd::apply_tangent(&m.block_cols, &dq, block.data_mut());
        let mut stretch = args.uninit(&self.outputs[2]);
        stretch.data_mut().copy_from_slice(&dq[S_LENGTH..WIDTH0]);
        let mut dims = args.uninit(&self.outputs[3]);
        for k in 0..3 {
            dims.data_mut()[k] = (0..nq).map(|j| sol.ddims_dq[k * nq + j] * dq[j]).sum();
        }
        Ok(OutputTangents::from_iter([body, block, stretch, dims]))
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

/// The options from the operator's attributes.
fn options(a: &eel_runtime::Attrs) -> Result<SectionalOptions, OpError> {
    Ok(SectionalOptions {
        rows: count_attr(NAME, a, "rows", 3)?,
        row_degree: count_attr(NAME, a, "row_degree", 0)?,
        stations: count_attr(NAME, a, "stations", 1)?,
        station_degree: count_attr(NAME, a, "station_degree", 0)?,
        centerline: a.float(NAME, "centerline")?,
        measure_at: a.float(NAME, "measure_at")?,
    })
}

pub(crate) fn register(r: &mut Registry) {
    let d = SectionalOptions::default();
    let int =
        |name: &'static str, v: usize| AttrSpec::optional(name, AttrKind::Int, Attr::Int(v as i64));
    r.register(
        OpInfo::new(
            NAME,
            "sectional FFD of a volume: width shape variables [n] (fractions, top to middle), height and length targets -> body control points, FFD block, stretches, dimensions",
            Arity::Fixed(vec!["width", "height", "length"]),
            vec![
                volume_spec(),
                int("rows", d.rows),
                int("row_degree", d.row_degree),
                int("stations", d.stations),
                int("station_degree", d.station_degree),
                AttrSpec::optional("centerline", AttrKind::Float, Attr::Float(d.centerline)),
                AttrSpec::optional("measure_at", AttrKind::Float, Attr::Float(d.measure_at)),
            ],
            |a| {
                let v = volume_attr(NAME, a)?;
                let model = SectionalFfd::new(&v, &options(a)?).map_err(|e| e.at(NAME))?;
                Ok(Arc::new(SectionalOp::new(Arc::new(model))) as Arc<dyn Operator>)
            },
        )
        .with_outputs(&["control_points", "ffd", "stretch", "dimensions"]),
    )
    .expect("geometry names are unique");
    let mut attrs = vec![
        volume_spec(),
        AttrSpec::required("points", AttrKind::Floats),
        int("rows", d.rows),
        int("row_degree", d.row_degree),
        int("stations", d.stations),
        int("station_degree", d.station_degree),
        AttrSpec::optional("centerline", AttrKind::Float, Attr::Float(d.centerline)),
    ];
    attrs.push(AttrSpec::optional(
        "measure_at",
        AttrKind::Float,
        Attr::Float(d.measure_at),
    ));
    r.register(OpInfo::new(
        POINTS,
        "points [n, 3] moved by the sectional FFD block itself (its `ffd` output): the exact free-form deformation of the points, a constant sparse linear map",
        Arity::Fixed(vec!["ffd"]),
        attrs,
        |a| {
            let v = volume_attr(POINTS, a)?;
            let model = SectionalFfd::new(&v, &options(a)?).map_err(|e| e.at(POINTS))?;
            let pts = a.floats(POINTS, "points")?;
            if pts.is_empty() || pts.len() % 3 != 0 || pts.iter().any(|x| !x.is_finite()) {
                return Err(OpError::invalid(
                    POINTS,
                    format!(
                        "`points` must be finite (x, y, z) triples, got {} numbers",
                        pts.len()
                    ),
                ));
            }
            let block = model.ffd().block();
            let b = block.bases();
            let (lo, hi) = model.ffd().bounds();
            let moved = FfdBlock::new([b[0].clone(), b[1].clone(), b[2].clone()], lo, hi, &pts)
                .map_err(|e| e.at(POINTS))?;
            let mut dims = block.counts();
            dims.push(3);
            Ok(Arc::new(LinearMap::new(
                POINTS,
                Arc::new(moved.embedding().clone()),
                3,
                Shape::new(&dims),
                Shape::new(&[pts.len() / 3, 3]),
            )?) as Arc<dyn Operator>)
        },
    ))
    .expect("geometry names are unique");
}

/// The name of the FFD-of-points operator.
const POINTS: &str = "geometry.ffd_points";

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{baseline_path, load_volume};
    use eel_runtime::check::Rng;
    use eel_runtime::{CheckOptions, Graph, check_program};

    fn model() -> (Arc<BSpline>, SectionalFfd) {
        let v = load_volume(&baseline_path()).unwrap();
        let m = SectionalFfd::new(&v, &SectionalOptions::default()).unwrap();
        (v, m)
    }

    #[test]
    fn zero_design_change_reproduces_the_baseline_and_its_measured_size() {
        let (v, m) = model();
        let [l, h, w] = m.baseline_dimensions();
        // README: length 0.4504 m, about 66.5 mm tall and 40.2 mm wide at the modules.
        assert!((l - 0.4504).abs() < 0.01 * 0.4504, "length {l}");
        assert!((h - 0.0665).abs() < 0.01 * 0.0665, "height {h}");
        assert!((w - 0.0402).abs() < 0.01 * 0.0402, "width {w}");
        let sol = m.solve(&[0.0; 4], h, l).unwrap();
        assert!(sol.q.iter().all(|x| x.abs() < 1e-15), "{:?}", sol.q);
        let mut cp = vec![0.0; v.control_points().len()];
        m.body_control_points(&sol.q, &mut cp);
        let err = cp
            .iter()
            .zip(v.control_points())
            .fold(0.0f64, |e, (a, b)| e.max((a - b).abs()));
        eprintln!("zero design reproduces the baseline to {err:.1e} m; dimensions {l} {h} {w}");
        assert!(err < 1e-12, "baseline reproduced to {err:e}");
    }

    #[test]
    fn targets_are_met_and_symmetry_is_kept_for_any_design() {
        let (_, m) = model();
        let mut rng = Rng::new(7);
        let (mut worst_target, mut worst_mirror, mut most_steps) = (0.0f64, 0.0f64, 0);
        for _ in 0..20 {
            let w: Vec<f64> = (0..4).map(|_| rng.uniform(-0.4, 1.0)).collect();
            let h = rng.uniform(0.04, 0.1335);
            let l = rng.uniform(0.35, 0.55);
            let sol = m.solve(&w, h, l).unwrap();
            let d = m.dimensions(&sol.q);
            assert!(
                (d[0] - l).abs() <= 1e-10 * l && (d[1] - h).abs() <= 1e-10 * h,
                "{d:?}"
            );
            assert!(sol.iterations <= 4, "{} Newton steps", sol.iterations);
            worst_target = worst_target.max(((d[0] - l) / l).abs().max(((d[1] - h) / h).abs()));
            most_steps = most_steps.max(sol.iterations);
            // The deformation maps mirrored points (about y = 0 and about z = 0) to
            // mirrored points: evaluate the deformed block at random points and their
            // mirror images.
            let mut cp = vec![0.0; m.ffd().control_points().len()];
            m.block_control_points(&sol.q, &mut cp);
            let block = BSpline::new(m.ffd().block().bases().to_vec(), 3, cp).unwrap();
            for _ in 0..10 {
                let s = [
                    rng.uniform(0.0, 1.0),
                    rng.uniform(0.0, 1.0),
                    rng.uniform(0.0, 1.0),
                ];
                let p = block.evaluate(&s);
                for (flip_y, flip_z) in [(true, false), (false, true), (true, true)] {
                    let t = [
                        s[0],
                        if flip_y { 1.0 - s[1] } else { s[1] },
                        if flip_z { 1.0 - s[2] } else { s[2] },
                    ];
                    let q = block.evaluate(&t);
                    let sy = if flip_y { -1.0 } else { 1.0 };
                    let sz = if flip_z { -1.0 } else { 1.0 };
                    worst_mirror = worst_mirror
                        .max((q[0] - p[0]).abs())
                        .max((q[1] - sy * p[1]).abs())
                        .max((q[2] - sz * p[2]).abs());
                    assert!((q[0] - p[0]).abs() < 1e-15);
                    assert!((q[1] - sy * p[1]).abs() < 1e-15, "{p:?} {q:?}");
                    assert!((q[2] - sz * p[2]).abs() < 1e-15, "{p:?} {q:?}");
                }
            }
            // The inner sections keep their z.
            let c = m.ffd().block().counts();
            let mut blk = vec![0.0; 3 * c[0] * c[1] * c[2]];
            m.block_control_points(&sol.q, &mut blk);
            for p in 0..c[0] * c[1] * c[2] {
                let k = p % c[2];
                if k == 1 || k == 2 {
                    assert_eq!(blk[3 * p + 2], m.ffd().control_points()[3 * p + 2]);
                }
            }
        }
        eprintln!(
            "targets met to {worst_target:.1e} (relative) in at most {most_steps} Newton steps; mirror symmetry {worst_mirror:.1e} m"
        );
    }

    #[test]
    fn ffd_points_moves_points_as_the_block_moves_the_body() {
        // geometry.ffd_points on the baseline's control points (as points) gives the
        // deformed body's control points for any design: the same FFD, applied to points.
        let (v, m) = model();
        let reg = crate::registry();
        let a = eel_runtime::Attrs::new()
            .with("volume", Attr::Str(baseline_path().display().to_string()))
            .with("points", Attr::Floats(v.control_points().to_vec()));
        let op = reg.build(POINTS, &a).unwrap();
        let sol = m.solve(&[0.3, -0.2, 0.5, 0.1], 0.08, 0.47).unwrap();
        let c = m.ffd().block().counts();
        let mut blk = vec![0.0; c[0] * c[1] * c[2] * 3];
        m.block_control_points(&sol.q, &mut blk);
        let mut body = vec![0.0; v.control_points().len()];
        m.body_control_points(&sol.q, &mut body);
        let shape = Shape::new(&[c[0], c[1], c[2], 3]);
        let mut g = Graph::new();
        let x = g.input("ffd", shape.clone()).unwrap();
        let y = g.apply(op.clone(), &[x]).unwrap()[0];
        g.output("y", y).unwrap();
        let out = g
            .compile()
            .unwrap()
            .evaluator()
            .eval(&[Tensor::new(shape.clone(), blk.clone()).unwrap()])
            .unwrap();
        let worst = out[0]
            .data()
            .iter()
            .zip(&body)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            worst < 1e-12,
            "ffd_points vs the body's control points: {worst:e} m"
        );
        // Linear map: derivatives against central differences and the dot-product test.
        let rep = eel_runtime::check_operator(
            op,
            &[Tensor::new(shape, blk).unwrap()],
            &CheckOptions::default(),
        )
        .unwrap();
        assert!(
            rep.fd_error < 1e-7 && rep.dot_error.unwrap() < 1e-12,
            "{rep}"
        );
        // Points outside the block are an error naming the point.
        let far = eel_runtime::Attrs::new()
            .with("volume", Attr::Str(baseline_path().display().to_string()))
            .with("points", Attr::Floats(vec![0.0, 0.0, 0.0, 0.0, 1.0, 0.0]));
        let e = reg.build(POINTS, &far).unwrap_err().to_string();
        assert!(
            e.contains("point 1") && e.contains("outside the FFD box"),
            "{e}"
        );
    }

    #[test]
    fn bad_designs_are_errors() {
        let (_, m) = model();
        let e = m.solve(&[0.0, -0.9, 0.0, 0.0], 0.066, 0.45).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("width variable 2 = -0.9 moves the outer section"),
            "{e}"
        );
        let e = m.solve(&[0.0; 4], -0.066, 0.45).unwrap_err();
        assert!(e.to_string().contains("must be positive"), "{e}");
        let e = m.solve(&[0.0; 3], 0.066, 0.45).unwrap_err();
        assert!(
            e.to_string()
                .contains("3 width variables given, the block has 4"),
            "{e}"
        );
        let v = load_volume(&baseline_path()).unwrap();
        let e = SectionalFfd::new(
            &v,
            &SectionalOptions {
                rows: 6,
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("`rows` must be odd"), "{e}");
        let e = SectionalFfd::new(
            &v,
            &SectionalOptions {
                measure_at: 0.5,
                ..Default::default()
            },
        )
        .unwrap_err();
        assert!(e.to_string().contains("does not cut the body"), "{e}");
    }

    #[test]
    fn operator_derivatives_against_finite_differences() {
        let (_, m) = model();
        let [l, h, _] = m.baseline_dimensions();
        let op: Arc<dyn Operator> = Arc::new(SectionalOp::new(Arc::new(m)));
        let mut g = Graph::new();
        let w = g.input("w", [4]).unwrap();
        let hh = g.input("h", []).unwrap();
        let ll = g.input("l", []).unwrap();
        let outs = g.apply(op, &[w, hh, ll]).unwrap();
        // The control points through a random projection (many of their derivatives are
        // round-off: points on the block's mid-plane x = x_c do not move with s_L), the
        // other outputs whole.
        let mut rng = Rng::new(9);
        let r = g.constant(rng.tensor([51, 15, 15, 3], -1.0, 1.0));
        let weighted = g.mul(outs[0], r).unwrap();
        let proj = g.sum(weighted, &[], false).unwrap();
        g.output("cp", proj).unwrap();
        for (i, o) in outs.iter().enumerate().skip(1) {
            g.output(&format!("y{i}"), *o).unwrap();
        }
        let prog = g.compile().unwrap();
        let x = [
            Tensor::vector(&[0.3, -0.2, 0.5, -0.1]),
            Tensor::scalar(0.8 * h),
            Tensor::scalar(1.05 * l),
        ];
        let rep = check_program(
            &prog,
            &x,
            &[0, 1, 2],
            &[0, 1, 2, 3],
            &CheckOptions::default(),
        )
        .unwrap();
        eprintln!("sectional_ffd {rep}");
        rep.verify_both_modes(1e-7, 1e-12).unwrap();
        // Each input alone (partial `wanted` sets), through the projected control points:
        // the other outputs have entries that are round-off in exact zero (the length
        // does not depend on the widths), which differences cannot resolve.
        for i in 0..3 {
            check_program(&prog, &x, &[i], &[0], &CheckOptions::default())
                .unwrap()
                .verify_both_modes(1e-7, 1e-12)
                .unwrap();
        }
    }
}
