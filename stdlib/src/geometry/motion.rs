//! `geometry.module_motion`: the static method's dynamic geometry (paper sec. III.B.1,
//! PHYSICS.md §5 and §8, "Static method"). One actuator module's static displacement
//! field at peak pressure (the FEM's) is turned into a periodic motion of the whole body:
//!
//! 1. **Fit.** The displacements `d_a` of the module's nodes, at their along-body
//!    coordinates `s_a = (u_a - u_0) / (u_1 - u_0)` (the parametric `u` of each node in the
//!    body's volume, normalized by the fitted module's range `[u_0, u_1]`), are fitted by
//!    least squares into a clamped B-spline of degree `p` (2) with `m` (5) coefficients
//!    along the module, constant across it (the paper's degree-(2, 0, 0), 5 x 1 x 1
//!    space): `c = (B^T B)^-1 B^T d`, `B_aj = N_j(s_a)`, one column per component.
//! 2. **Modules.** The same field drives every module `i` (its range `[u_0^i, u_1^i]` in
//!    the volume's `u`): a point of the body at `u` has the module coordinate
//!    `s = (u - u_0^i)/(u_1^i - u_0^i)` and the module's displacement there is
//!    `e_i(s) = sum_j E_j(s) c_j` with `E_j(s) = N_j(s)` inside the module and, outside,
//!    the rigid propagation of the nearer edge: `E_j(s) = N_j(1) + N_j'(1)(s - 1)` ahead
//!    (`s > 1`), `N_j(0) + N_j'(0) s` behind (`s < 0`): the edge's displacement plus its
//!    along-body derivative times the distance. Contributions of all modules add.
//! 3. **Time.** Module `i` at phase `psi = 2 pi k / steps - phi_i` (step `k` of one
//!    period) has the paper's weight `w = sin psi + 1`: for `w >= 1` the field `(w - 1) e`,
//!    otherwise the mirrored field `(1 - w) e~`, where the mirror multiplies component `c`
//!    by `mirror_c` (default `(1, 1, -1)`: the other chamber's bending is the reflection
//!    in the body's centre plane z = 0). Per component the weight is therefore
//!    `g_c(psi) = sin psi` when `sin psi >= 0` and `-mirror_c sin psi` otherwise
//!    (`sin psi` for z, `|sin psi|` for x and y).
//!
//! Outputs: `displacement [steps, n, 3]` of the `n` target points and `rate
//! [steps, n, 3]`, its exact derivative with respect to the phase (`g_c'(psi)`: `cos psi`
//! or `-mirror_c cos psi`), so that node velocities are `2 pi f rate` (analytic in time,
//! not finite differences). The map from `d` to both outputs is linear with constant
//! coefficients (every parametric coordinate is fixed), so the vjp is its transpose and
//! the jvp the map itself.

use super::bspline::Basis;
use eel_runtime::operator::{InputCotangents, OutputTangents, expect_arity};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, Attrs, DerivArgs, OpError, OpInfo, Operator, Registry, Saved,
    Shape, Tensor, Uses,
};
use nalgebra::DMatrix;
use std::f64::consts::PI;
use std::sync::Arc;

const NAME: &str = "geometry.module_motion";

/// The built operator: the fit, the modules' evaluation rows and the time weights.
#[derive(Debug, Clone, PartialEq)]
pub struct ModuleMotion {
    n_source: usize,
    n_points: usize,
    m: usize,
    steps: usize,
    /// `[m, n_source]`: `c = fit d`.
    fit: Vec<f64>,
    /// Per module, `[n_points, m]` evaluation rows (with rigid propagation).
    rows: Vec<Vec<f64>>,
    /// `[steps, modules, 3]` weights `g_c(psi)`.
    value: Vec<f64>,
    /// `[steps, modules, 3]` phase derivatives `g_c'(psi)`.
    rate: Vec<f64>,
}

/// The settings of [`ModuleMotion::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct MotionSpec {
    /// Parametric `u` of each node of the fitted module (the FEM mesh).
    pub source: Vec<f64>,
    /// `[u_0, u_1]` of the fitted module (`None`: the range of `source`).
    pub fit_range: Option<[f64; 2]>,
    /// Parametric `u` of each target point.
    pub points: Vec<f64>,
    /// `[u_0, u_1]` of each module.
    pub modules: Vec<[f64; 2]>,
    /// Phase lag of each module (rad).
    pub phases: Vec<f64>,
    /// Samples per period.
    pub steps: usize,
    /// Coefficients of the fit along the module.
    pub coefficients: usize,
    /// Degree of the fit.
    pub degree: usize,
    /// Component signs of the mirrored field.
    pub mirror: [f64; 3],
}

fn invalid(msg: impl Into<String>) -> OpError {
    OpError::invalid(NAME, msg.into())
}

impl ModuleMotion {
    /// Builds the maps; errors name what is wrong.
    pub fn new(s: &MotionSpec) -> Result<Self, OpError> {
        if s.source.is_empty() || s.points.is_empty() {
            return Err(invalid("`source` and `points` must not be empty"));
        }
        if s.modules.is_empty() {
            return Err(invalid("`modules` needs at least one [u0, u1] pair"));
        }
        if s.phases.len() != s.modules.len() {
            return Err(invalid(format!(
                "{} phases for {} modules: give one phase per module",
                s.phases.len(),
                s.modules.len()
            )));
        }
        if s.steps == 0 {
            return Err(invalid("`steps` must be positive"));
        }
        let all = s.source.iter().chain(&s.points).chain(&s.phases);
        if all
            .chain(s.modules.iter().flatten())
            .any(|v| !v.is_finite())
        {
            return Err(invalid("the attributes hold a non-finite number"));
        }
        for (i, &[a, b]) in s.modules.iter().enumerate() {
            if b <= a {
                return Err(invalid(format!(
                    "module {i}'s range [{a}, {b}] is empty: give [u0, u1] with u0 < u1"
                )));
            }
        }
        let [f0, f1] = s.fit_range.unwrap_or_else(|| {
            let lo = s.source.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = s.source.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            [lo, hi]
        });
        if f1 <= f0 {
            return Err(invalid(format!(
                "the fitted module's range [{f0}, {f1}] is empty (all source points at one u?)"
            )));
        }
        let basis = Basis::uniform(s.degree, s.coefficients).map_err(|e| invalid(e.to_string()))?;
        let m = s.coefficients;
        let p = s.degree;
        // Least-squares fit: (B^T B) c = B^T d.
        let n = s.source.len();
        let mut b = vec![0.0; n * m];
        let mut vals = vec![0.0; p + 1];
        for (a, &u) in s.source.iter().enumerate() {
            let t = ((u - f0) / (f1 - f0)).clamp(0.0, 1.0);
            let first = basis.eval(t, &mut vals);
            for (j, v) in vals.iter().enumerate() {
                b[a * m + first + j] = *v;
            }
        }
        let bm = DMatrix::from_row_slice(n, m, &b);
        let normal = bm.transpose() * &bm;
        let chol = normal.cholesky().ok_or_else(|| {
            invalid(format!(
                "the fit of {m} coefficients is singular: the {n} source points do not span the module"
            ))
        })?;
        let fit_m = chol.solve(&bm.transpose());
        let mut fit = vec![0.0; m * n];
        for j in 0..m {
            for a in 0..n {
                fit[j * n + a] = fit_m[(j, a)];
            }
        }
        // Evaluation rows with rigid propagation outside each module.
        let mut ders = vec![0.0; 2 * (p + 1)];
        let edge = |t: f64, ders: &mut [f64]| -> (Vec<f64>, Vec<f64>) {
            let first = basis.eval_derivs(t, 1, ders);
            let mut v = vec![0.0; m];
            let mut d = vec![0.0; m];
            for j in 0..=p {
                v[first + j] = ders[j];
                d[first + j] = ders[p + 1 + j];
            }
            (v, d)
        };
        let (v0, d0) = edge(0.0, &mut ders);
        let (v1, d1) = edge(1.0, &mut ders);
        let rows = s
            .modules
            .iter()
            .map(|&[a, bb]| {
                let mut r = vec![0.0; s.points.len() * m];
                for (q, &u) in s.points.iter().enumerate() {
                    let t = (u - a) / (bb - a);
                    let row = &mut r[q * m..(q + 1) * m];
                    if t > 1.0 {
                        for j in 0..m {
                            row[j] = v1[j] + d1[j] * (t - 1.0);
                        }
                    } else if t < 0.0 {
                        for j in 0..m {
                            row[j] = v0[j] + d0[j] * t;
                        }
                    } else {
                        let first = basis.eval(t, &mut vals);
                        for (j, v) in vals.iter().enumerate() {
                            row[first + j] = *v;
                        }
                    }
                }
                r
            })
            .collect();
        let nm = s.modules.len();
        let mut value = vec![0.0; s.steps * nm * 3];
        let mut rate = vec![0.0; s.steps * nm * 3];
        for k in 0..s.steps {
            for (i, phi) in s.phases.iter().enumerate() {
                let psi = 2.0 * PI * k as f64 / s.steps as f64 - phi;
                // Round-off zeros (sin pi = 1.2e-16) are exact zeros.
                let snap = |v: f64| if v.abs() < 1e-14 { 0.0 } else { v };
                let (sn, cs) = psi.sin_cos();
                let (sn, cs) = (snap(sn), snap(cs));
                for c in 0..3 {
                    let sign = if sn >= 0.0 { 1.0 } else { -s.mirror[c] };
                    value[(k * nm + i) * 3 + c] = sign * sn;
                    rate[(k * nm + i) * 3 + c] = sign * cs;
                }
            }
        }
        Ok(ModuleMotion {
            n_source: n,
            n_points: s.points.len(),
            m,
            steps: s.steps,
            fit,
            rows,
            value,
            rate,
        })
    }

    /// The fitted coefficients `[m, 3]` of a displacement field `[n_source, 3]`.
    pub fn coefficients(&self, d: &[f64]) -> Vec<f64> {
        let n = self.n_source;
        let mut c = vec![0.0; self.m * 3];
        for j in 0..self.m {
            let row = &self.fit[j * n..(j + 1) * n];
            for (a, w) in row.iter().enumerate() {
                for k in 0..3 {
                    c[j * 3 + k] += w * d[a * 3 + k];
                }
            }
        }
        c
    }

    /// Both outputs of the linear map (displacement, rate) for an input `d`.
    fn apply(&self, d: &[f64], disp: &mut [f64], rate: &mut [f64]) {
        let c = self.coefficients(d);
        let (np, m, nm) = (self.n_points, self.m, self.rows.len());
        let e: Vec<Vec<f64>> = self
            .rows
            .iter()
            .map(|r| {
                let mut e = vec![0.0; np * 3];
                for q in 0..np {
                    for j in 0..m {
                        let w = r[q * m + j];
                        for k in 0..3 {
                            e[q * 3 + k] += w * c[j * 3 + k];
                        }
                    }
                }
                e
            })
            .collect();
        disp.fill(0.0);
        rate.fill(0.0);
        for step in 0..self.steps {
            let out = step * np * 3;
            for (i, ei) in e.iter().enumerate() {
                let g = &self.value[(step * nm + i) * 3..(step * nm + i) * 3 + 3];
                let h = &self.rate[(step * nm + i) * 3..(step * nm + i) * 3 + 3];
                for q in 0..np {
                    for k in 0..3 {
                        disp[out + q * 3 + k] += g[k] * ei[q * 3 + k];
                        rate[out + q * 3 + k] += h[k] * ei[q * 3 + k];
                    }
                }
            }
        }
    }

    /// The transpose of [`Self::apply`]: the cotangent of `d` from those of the outputs.
    fn transpose(&self, gd: Option<&[f64]>, gr: Option<&[f64]>) -> Vec<f64> {
        let (np, m, nm, n) = (self.n_points, self.m, self.rows.len(), self.n_source);
        let mut cbar = vec![0.0; m * 3];
        for (i, r) in self.rows.iter().enumerate() {
            let mut ebar = vec![0.0; np * 3];
            for step in 0..self.steps {
                let out = step * np * 3;
                let g = &self.value[(step * nm + i) * 3..(step * nm + i) * 3 + 3];
                let h = &self.rate[(step * nm + i) * 3..(step * nm + i) * 3 + 3];
                for q in 0..np {
                    for k in 0..3 {
                        let mut v = 0.0;
                        if let Some(gd) = gd {
                            v += g[k] * gd[out + q * 3 + k];
                        }
                        if let Some(gr) = gr {
                            v += h[k] * gr[out + q * 3 + k];
                        }
                        ebar[q * 3 + k] += v;
                    }
                }
            }
            for q in 0..np {
                for j in 0..m {
                    let w = r[q * m + j];
                    for k in 0..3 {
                        cbar[j * 3 + k] += w * ebar[q * 3 + k];
                    }
                }
            }
        }
        let mut dbar = vec![0.0; n * 3];
        for j in 0..m {
            let row = &self.fit[j * n..(j + 1) * n];
            for (a, w) in row.iter().enumerate() {
                for k in 0..3 {
                    dbar[a * 3 + k] += w * cbar[j * 3 + k];
                }
            }
        }
        dbar
    }

    fn build(a: &Attrs) -> Result<Self, OpError> {
        let floats = |name: &str| a.floats(NAME, name);
        let pairs = floats("modules")?;
        if pairs.len() % 2 != 0 || pairs.is_empty() {
            return Err(invalid(format!(
                "`modules` must be [u0, u1] pairs (an even count), got {} numbers",
                pairs.len()
            )));
        }
        let modules: Vec<[f64; 2]> = pairs.chunks(2).map(|c| [c[0], c[1]]).collect();
        let mut phases = floats("phases")?;
        if phases.is_empty() {
            phases = (0..modules.len())
                .map(|i| i as f64 * 2.0 * PI / 3.0)
                .collect();
        }
        let range = floats("fit_range")?;
        let fit_range = match range.as_slice() {
            [] => None,
            [x, y] => Some([*x, *y]),
            _ => return Err(invalid("`fit_range` must be [u0, u1] or empty")),
        };
        let mirror = floats("mirror")?;
        let [mx, my, mz] = mirror.as_slice() else {
            return Err(invalid("`mirror` must be three component signs"));
        };
        let int = |name: &str| -> Result<usize, OpError> {
            let v = a.int(NAME, name)?;
            usize::try_from(v)
                .ok()
                .filter(|&v| v > 0)
                .ok_or_else(|| invalid(format!("`{name}` must be positive, got {v}")))
        };
        ModuleMotion::new(&MotionSpec {
            source: floats("source")?,
            fit_range,
            points: floats("points")?,
            modules,
            phases,
            steps: int("steps")?,
            coefficients: int("coefficients")?,
            degree: int("degree")?,
            mirror: [*mx, *my, *mz],
        })
    }
}

impl Operator for ModuleMotion {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(NAME, inputs, 1)?;
        if inputs[0].dims() != [self.n_source, 3] {
            return Err(OpError::shape(
                NAME,
                inputs,
                format!(
                    "the displacement must have shape [{}, 3] (one row per `source` point)",
                    self.n_source
                ),
            ));
        }
        let s = Shape::new(&[self.steps, self.n_points, 3]);
        Ok(vec![s.clone(), s])
    }

    fn forward(&self, inputs: &[&Tensor], out: &mut [Tensor], _: bool) -> Result<Saved, OpError> {
        if let Some(v) = inputs[0].data().iter().find(|v| !v.is_finite()) {
            return Err(invalid(format!(
                "the displacement holds a non-finite value ({v})"
            )));
        }
        let (a, b) = out.split_at_mut(1);
        self.apply(inputs[0].data(), a[0].data_mut(), b[0].data_mut());
        Ok(None)
    }

    fn uses(&self, _: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        _: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let d = self.transpose(Some(cot[0].data()), Some(cot[1].data()));
        let mut t = args.uninit(args.input_shape(0));
        t.data_mut().copy_from_slice(&d);
        Ok(vec![Some(t)].into())
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let mut a = args.uninit(args.output_shape(0));
        let mut b = args.uninit(args.output_shape(1));
        match tan[0] {
            Some(t) => self.apply(t.data(), a.data_mut(), b.data_mut()),
            None => {
                a.data_mut().fill(0.0);
                b.data_mut().fill(0.0);
            }
        }
        Ok(vec![a, b].into())
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

/// Registers `geometry.module_motion`.
pub(crate) fn register(r: &mut Registry) {
    r.register(
        OpInfo::new(
            NAME,
            "the static method's dynamic geometry: one module's static displacement field [N, 3] fitted along the module, driving every module with sinusoidal weights and rigid propagation -> displacement and phase rate [steps, n, 3] of n points",
            Arity::Fixed(vec!["displacement"]),
            vec![
                AttrSpec::required("source", AttrKind::Floats),
                AttrSpec::required("points", AttrKind::Floats),
                AttrSpec::required("modules", AttrKind::Floats),
                AttrSpec::optional("fit_range", AttrKind::Floats, Attr::Floats(vec![])),
                AttrSpec::optional("phases", AttrKind::Floats, Attr::Floats(vec![])),
                AttrSpec::optional("steps", AttrKind::Int, Attr::Int(20)),
                AttrSpec::optional("coefficients", AttrKind::Int, Attr::Int(5)),
                AttrSpec::optional("degree", AttrKind::Int, Attr::Int(2)),
                AttrSpec::optional("mirror", AttrKind::Floats, Attr::Floats(vec![1.0, 1.0, -1.0])),
            ],
            |a| Ok(Arc::new(ModuleMotion::build(a)?) as Arc<dyn Operator>),
        )
        .with_outputs(&["displacement", "rate"]),
    )
    .expect("geometry names are unique");
}

#[cfg(test)]
mod tests {
    use super::*;
    use eel_runtime::check::Rng;
    use eel_runtime::{CheckOptions, check_operator};

    fn spec() -> MotionSpec {
        // A module of 40 nodes on [0.4, 0.6]; three modules; points along the body.
        MotionSpec {
            source: (0..40).map(|i| 0.4 + 0.2 * i as f64 / 39.0).collect(),
            fit_range: None,
            points: (0..23).map(|i| i as f64 / 22.0).collect(),
            modules: vec![[0.6, 0.8], [0.4, 0.6], [0.2, 0.4]],
            phases: vec![0.0, 2.0 * PI / 3.0, 4.0 * PI / 3.0],
            steps: 12,
            coefficients: 5,
            degree: 2,
            mirror: [1.0, 1.0, -1.0],
        }
    }

    #[test]
    fn a_quadratic_field_is_fitted_exactly_and_propagated_linearly() {
        // d(s) = (s^2, 0.5 s, s - s^2) lies in the degree-2 space: the fit reproduces it,
        // inside the module the points see it, outside they see the edge's tangent line.
        let s = spec();
        let op = ModuleMotion::new(&MotionSpec {
            modules: vec![[0.4, 0.6]],
            phases: vec![0.0],
            steps: 4,
            ..s.clone()
        })
        .unwrap();
        let field = |t: f64| [t * t, 0.5 * t, t - t * t];
        let d: Vec<f64> = s
            .source
            .iter()
            .flat_map(|&u| field((u - 0.4) / 0.2))
            .collect();
        let mut disp = vec![0.0; 4 * s.points.len() * 3];
        let mut rate = disp.clone();
        op.apply(&d, &mut disp, &mut rate);
        // Step 1 of 4: psi = pi/2, weight 1 on every component; rate cos = 0.
        let np = s.points.len();
        for (q, &u) in s.points.iter().enumerate() {
            let t = (u - 0.4) / 0.2;
            let want = if t > 1.0 {
                let (e, de) = (field(1.0), [2.0, 0.5, -1.0]);
                [0, 1, 2].map(|k| e[k] + de[k] * (t - 1.0))
            } else if t < 0.0 {
                let (e, de) = (field(0.0), [0.0, 0.5, 1.0]);
                [0, 1, 2].map(|k| e[k] + de[k] * t)
            } else {
                field(t)
            };
            for k in 0..3 {
                let got = disp[np * 3 + q * 3 + k];
                assert!(
                    (got - want[k]).abs() < 1e-12,
                    "point {q} comp {k}: {got} vs {}",
                    want[k]
                );
                assert!(rate[np * 3 + q * 3 + k].abs() < 1e-12);
            }
        }
        // Step 3 of 4: psi = 3 pi/2, sin = -1: the mirror (x, y kept, z negated) with
        // weight 1, i.e. (x, y, -z) of the field.
        for q in 0..np {
            for k in 0..3 {
                let sign = if k == 2 { -1.0 } else { 1.0 };
                let a = disp[3 * np * 3 + q * 3 + k];
                let b = disp[np * 3 + q * 3 + k];
                assert!((a - sign * b).abs() < 1e-12);
            }
        }
        // Step 2 of 4 (t = T/2): psi = pi, no displacement; the rate is cos pi = -1 times
        // the field (at the kink of |sin psi| in x and y the sin >= 0 branch is taken).
        for q in 0..np {
            for k in 0..3 {
                assert!(disp[2 * np * 3 + q * 3 + k].abs() < 1e-12);
                let want = -disp[np * 3 + q * 3 + k];
                assert!((rate[2 * np * 3 + q * 3 + k] - want).abs() < 1e-12);
            }
        }
        // Step 0: psi = 0: no displacement; the rate is d/dpsi sin = 1 times the field.
        for q in 0..np {
            for k in 0..3 {
                assert!(disp[q * 3 + k].abs() < 1e-12);
                assert!((rate[q * 3 + k] - disp[np * 3 + q * 3 + k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn the_rate_is_the_phase_derivative_of_the_displacement() {
        // Central differences in time: build the operator on a fine grid, compare the rate
        // at step k with (disp[k+1] - disp[k-1]) / (2 dpsi) where sin does not change sign.
        let s = MotionSpec {
            steps: 720,
            ..spec()
        };
        let op = ModuleMotion::new(&s).unwrap();
        let mut rng = Rng::new(3);
        let d: Vec<f64> = (0..s.source.len() * 3)
            .map(|_| rng.uniform(-1.0, 1.0))
            .collect();
        let np = s.points.len();
        let mut disp = vec![0.0; s.steps * np * 3];
        let mut rate = disp.clone();
        op.apply(&d, &mut disp, &mut rate);
        let dpsi = 2.0 * PI / s.steps as f64;
        for k in [37, 101, 290, 500] {
            for j in 0..np * 3 {
                let fd = (disp[(k + 1) * np * 3 + j] - disp[(k - 1) * np * 3 + j]) / (2.0 * dpsi);
                let r = rate[k * np * 3 + j];
                assert!(
                    (fd - r).abs() < 1e-4 * (1.0 + r.abs()),
                    "step {k} entry {j}: {fd} vs {r}"
                );
            }
        }
    }

    #[test]
    fn derivatives_match_finite_differences_and_the_dot_product_test() {
        // Unequal modules and phases: with equal ones, some outputs are exact zeros (the
        // three rigid propagations cancel), whose rows the harness can only see as noise.
        let s = MotionSpec {
            modules: vec![[0.62, 0.8], [0.4, 0.6], [0.15, 0.37]],
            phases: vec![0.0, 2.0, 4.4],
            ..spec()
        };
        let op = Arc::new(ModuleMotion::new(&s).unwrap());
        let mut rng = Rng::new(11);
        let d = rng.tensor([s.source.len(), 3], -1e-3, 1e-3);
        let rep = check_operator(op, &[d], &CheckOptions::default()).unwrap();
        // Linear map: differences are exact to round-off.
        assert!(rep.fd_error < 1e-7, "{rep}");
        assert!(rep.fwd_rev_error.unwrap() < 1e-12, "{rep}");
        assert!(rep.dot_error.unwrap() < 1e-12, "{rep}");
    }

    #[test]
    fn bad_settings_are_clear_errors() {
        let s = spec();
        let e = ModuleMotion::new(&MotionSpec {
            modules: vec![[0.5, 0.5]],
            phases: vec![0.0],
            ..s.clone()
        })
        .unwrap_err();
        assert!(e.to_string().contains("is empty"), "{e}");
        let e = ModuleMotion::new(&MotionSpec {
            phases: vec![0.0],
            ..s.clone()
        })
        .unwrap_err();
        assert!(e.to_string().contains("one phase per module"), "{e}");
        let e = ModuleMotion::new(&MotionSpec {
            source: vec![0.5; 10],
            ..s.clone()
        })
        .unwrap_err();
        assert!(e.to_string().contains("range"), "{e}");
        let op = ModuleMotion::new(&s).unwrap();
        let e = op.output_shapes(&[&Shape::new(&[3, 3])]).unwrap_err();
        assert!(e.to_string().contains("[40, 3]"), "{e}");
    }
}
