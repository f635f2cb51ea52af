//! `beam.section`: composite cross-section properties from a wire-frame of the section.
//!
//! A section is a closed polygon of points `(y, z)` (height, width; the beam's
//! center-line at the origin, either orientation) filled with silicone, plus a thin stiff
//! constraint plate in the center plane `z = 0`, of thickness `t_p`, spanning the
//! polygon's chord on that plane (`y_lo .. y_hi`, the outermost crossings of the
//! boundary with `z = 0`). The plate replaces the silicone it overlaps. Materials input:
//! `[E_s, nu_s, rho_s, E_p, nu_p, rho_p, t_p]`.
//!
//! Polygon integrals by Green's theorem over the edges `(y_i, z_i) → (y_j, z_j)`,
//! `c = y_i z_j - y_j z_i`: `A = Σ c/2`, `∫y = Σ (y_i + y_j) c/6`, `∫z = Σ (z_i + z_j) c/6`,
//! `∫y² = Σ (y_i² + y_i y_j + y_j²) c/12`, `∫z² = Σ (z_i² + z_i z_j + z_j²) c/12`. Plate:
//! `A_p = h t_p`, `∫y = t_p (y_hi² - y_lo²)/2`, `∫y² = t_p (y_hi³ - y_lo³)/3`,
//! `∫z² = h t_p³/12` (`h = y_hi - y_lo`). Composite (`Σ` over silicone and plate with
//! weights `E_s` and `E_p - E_s`):
//!
//! ```text
//! EA = Σ E A,  z_n = Σ E ∫z / EA,  y_n = Σ E ∫y / EA,
//! EI_y = Σ E ∫z² - EA z_n²   (bending in the x-z plane, about the height axis y),
//! EI_z = Σ E ∫y² - EA y_n²,
//! GJ = G_s A_s⁴/(4π² I_p,s) + (G_p - G_s) h t_p³/3,   G = E/(2(1 + nu)),
//! rho_A = Σ rho A,  rho_J = Σ rho (∫y² + ∫z²) - rho_A (y_m² + z_m²),
//! ```
//!
//! (`A⁴/(4π² I_p)` is Saint-Venant's torsion estimate, exact for an ellipse; `I_p,s` is
//! the silicone's polar moment about its centroid; `(y_m, z_m)` the mass centroid.)
//! Actuation: the chamber side is the part of the polygon with `z ≥ 0` (clipped at
//! `z = 0`): `chamber = [A_half, zbar]`, its area and its centroid's distance from the
//! center plane, so the actuator moment is `M_max = 2 p A_half zbar`.
//!
//! Inputs: `points [m, 2]` (one section) or `[s, m, 2]` (a batch), `materials [7]`.
//! Outputs (record): `props [6]` or `[s, 6]` (`[EA, EI_y, EI_z, GJ, rho_A, rho_J]`, the
//! beam operators' layout) and `chamber [2]` or `[s, 2]`. Derivatives: the formulas run
//! on dual numbers ([`crate::numeric::Dual`]), one pass per input entry (reverse) or per direction
//! (forward); they are exact wherever no point lies on `z = 0` (where the clipping and
//! the chord have kinks).

use super::{BeamError, BeamResult};
use crate::numeric::{Dual, Real};
use eel_runtime::operator::{InputCotangents, OutputTangents, expect_arity};
use eel_runtime::{
    Arity, DerivArgs, OpError, OpInfo, Operator, Registry, Saved, Shape, Tensor, Uses,
};
use std::f64::consts::PI;
use std::sync::Arc;

const NAME: &str = "beam.section";

/// Number of material parameters.
pub const N_MATERIALS: usize = 7;

fn poly_integrals<T: Real>(p: &[[T; 2]]) -> [T; 5] {
    let z = T::cst(0.0);
    let mut s = [z; 5];
    for i in 0..p.len() {
        let [yi, zi] = p[i];
        let [yj, zj] = p[(i + 1) % p.len()];
        let c = yi * zj - yj * zi;
        s[0] = s[0] + c;
        s[1] = s[1] + (yi + yj) * c;
        s[2] = s[2] + (zi + zj) * c;
        s[3] = s[3] + (yi * yi + yi * yj + yj * yj) * c;
        s[4] = s[4] + (zi * zi + zi * zj + zj * zj) * c;
    }
    let f = [2.0, 6.0, 6.0, 12.0, 12.0];
    std::array::from_fn(|k| s[k] / T::cst(f[k]))
}

/// The part of the polygon with `z ≥ 0`.
fn clip_upper<T: Real>(p: &[[T; 2]]) -> Vec<[T; 2]> {
    let mut out = Vec::new();
    for i in 0..p.len() {
        let a = p[i];
        let b = p[(i + 1) % p.len()];
        let (ina, inb) = (a[1].val() >= 0.0, b[1].val() >= 0.0);
        if ina != inb {
            let t = a[1] / (a[1] - b[1]);
            out.push([a[0] + t * (b[0] - a[0]), T::cst(0.0)]);
        }
        if inb {
            out.push(b);
        }
    }
    out
}

/// Properties `[EA, EI_y, EI_z, GJ, rho_A, rho_J]` and `[A_half, zbar]` of one section.
pub fn section_properties<T: Real>(
    p: &[[T; 2]],
    mat: [T; N_MATERIALS],
) -> BeamResult<([T; 6], [T; 2])> {
    if p.len() < 3 {
        return Err(BeamError::invalid(format!(
            "a section needs at least 3 points, got {}",
            p.len()
        )));
    }
    let [es, nus, rhos, ep, nup, rhop, tp] = mat;
    let mut s = poly_integrals(p);
    let sign = if s[0].val() < 0.0 { -1.0 } else { 1.0 };
    if s[0].val().is_nan() || s[0].val() == 0.0 {
        return Err(BeamError::invalid("the section polygon has zero area"));
    }
    for v in &mut s {
        *v = *v * T::cst(sign);
    }
    let [a, sy, sz, iyy, izz] = s;
    // The chord on z = 0.
    let mut ys: Vec<T> = Vec::new();
    for i in 0..p.len() {
        let (u, w) = (p[i], p[(i + 1) % p.len()]);
        if (u[1].val() > 0.0) != (w[1].val() > 0.0) {
            let t = u[1] / (u[1] - w[1]);
            ys.push(u[0] + t * (w[0] - u[0]));
        }
    }
    if ys.len() < 2 {
        return Err(BeamError::invalid(
            "the section boundary does not cross its center plane z = 0 twice",
        ));
    }
    let lo = ys
        .iter()
        .copied()
        .fold(ys[0], |m, y| if y.val() < m.val() { y } else { m });
    let hi = ys
        .iter()
        .copied()
        .fold(ys[0], |m, y| if y.val() > m.val() { y } else { m });
    let h = hi - lo;
    let c = T::cst;
    let ap = h * tp;
    let syp = tp * (hi * hi - lo * lo) / c(2.0);
    let iyyp = tp * (hi * hi * hi - lo * lo * lo) / c(3.0);
    let izzp = h * tp * tp * tp / c(12.0);
    let de = ep - es;
    let ea = es * a + de * ap;
    let yn = (es * sy + de * syp) / ea;
    let zn = es * sz / ea;
    let eiy = es * izz + de * izzp - ea * zn * zn;
    let eiz = es * iyy + de * iyyp - ea * yn * yn;
    let gs = es / (c(2.0) * (c(1.0) + nus));
    let gp = ep / (c(2.0) * (c(1.0) + nup));
    let ips = iyy - sy * sy / a + izz - sz * sz / a;
    let gj = gs * a * a * a * a / (c(4.0 * PI * PI) * ips) + (gp - gs) * h * tp * tp * tp / c(3.0);
    let dr = rhop - rhos;
    let rha = rhos * a + dr * ap;
    let ym = (rhos * sy + dr * syp) / rha;
    let zm = rhos * sz / rha;
    let rhj = rhos * (iyy + izz) + dr * (iyyp + izzp) - rha * (ym * ym + zm * zm);
    let up = clip_upper(p);
    let su = poly_integrals(&up);
    let au = su[0] * c(sign);
    if au.val().is_nan() || au.val() <= 0.0 {
        return Err(BeamError::invalid(
            "the section has no area on the chamber side z > 0",
        ));
    }
    let zbar = su[2] * c(sign) / au;
    Ok(([ea, eiy, eiz, gj, rha, rhj], [au, zbar]))
}

/// The `beam.section` operator.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct BeamSection;

struct Layout {
    sections: usize,
    points: usize,
    batched: bool,
}

fn layout(inputs: &[&Shape]) -> Result<Layout, OpError> {
    let l = match inputs[0].dims() {
        [m, 2] => Layout {
            sections: 1,
            points: *m,
            batched: false,
        },
        [s, m, 2] => Layout {
            sections: *s,
            points: *m,
            batched: true,
        },
        _ => {
            return Err(OpError::shape(
                NAME,
                inputs,
                "points must have shape [m, 2] or [sections, m, 2] (y, z)",
            ));
        }
    };
    if l.points < 3 {
        return Err(OpError::shape(
            NAME,
            inputs,
            "a section needs at least 3 points",
        ));
    }
    if inputs[1].dims() != [N_MATERIALS] {
        return Err(OpError::shape(
            NAME,
            inputs,
            "materials must have shape [7]: [E_s, nu_s, rho_s, E_p, nu_p, rho_p, t_p]",
        ));
    }
    Ok(l)
}

fn check_materials(m: &[f64]) -> Result<(), OpError> {
    let ok = m.iter().all(|v| v.is_finite())
        && m[0] > 0.0
        && m[3] > 0.0
        && m[6] >= 0.0
        && m[2] >= 0.0
        && m[5] >= 0.0
        && m[1] > -1.0
        && m[4] > -1.0;
    if ok {
        Ok(())
    } else {
        Err(OpError::invalid(
            NAME,
            format!("materials {m:?} must be finite with E > 0, nu > -1, rho >= 0, t_p >= 0"),
        ))
    }
}

impl BeamSection {
    fn eval_dual(
        pts: &[f64],
        mat: &[f64],
        seed_p: &[f64],
        seed_m: &[f64],
    ) -> Result<([Dual; 6], [Dual; 2]), OpError> {
        let p: Vec<[Dual; 2]> = (0..pts.len() / 2)
            .map(|i| {
                [
                    Dual::new(pts[2 * i], seed_p[2 * i]),
                    Dual::new(pts[2 * i + 1], seed_p[2 * i + 1]),
                ]
            })
            .collect();
        let m = std::array::from_fn(|i| Dual::new(mat[i], seed_m[i]));
        section_properties(&p, m).map_err(|e| e.at(NAME))
    }
}

impl Operator for BeamSection {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(NAME, inputs, 2)?;
        let l = layout(inputs)?;
        Ok(if l.batched {
            vec![Shape::new(&[l.sections, 6]), Shape::new(&[l.sections, 2])]
        } else {
            vec![Shape::new(&[6]), Shape::new(&[2])]
        })
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let l = layout(&[inputs[0].shape(), inputs[1].shape()])?;
        if !inputs[0].is_finite() {
            return Err(OpError::invalid(
                NAME,
                "points must be finite (got NaN or infinity)",
            ));
        }
        let mat = inputs[1].data();
        check_materials(mat)?;
        let mat: [f64; N_MATERIALS] = std::array::from_fn(|i| mat[i]);
        let (po, co) = outputs.split_at_mut(1);
        for s in 0..l.sections {
            let d = &inputs[0].data()[s * 2 * l.points..(s + 1) * 2 * l.points];
            let p: Vec<[f64; 2]> = d.chunks(2).map(|c| [c[0], c[1]]).collect();
            let (pr, ch) = section_properties(&p, mat)
                .map_err(|e| e.context(format!("section {s}")).at(NAME))?;
            po[0].data_mut()[6 * s..6 * s + 6].copy_from_slice(&pr);
            co[0].data_mut()[2 * s..2 * s + 2].copy_from_slice(&ch);
        }
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::INPUTS
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let l = layout(&[args.input_shape(0), args.input_shape(1)])?;
        let pts = args.input(0)?.data();
        let mat = args.input(1)?.data();
        let np = 2 * l.points;
        let mut gp = vec![0.0; pts.len()];
        let mut gm = vec![0.0; N_MATERIALS];
        for s in 0..l.sections {
            let d = &pts[s * np..(s + 1) * np];
            let wp = &cot[0].data()[6 * s..6 * s + 6];
            let wc = &cot[1].data()[2 * s..2 * s + 2];
            if wp.iter().chain(wc).all(|&w| w == 0.0) {
                continue;
            }
            let contract = |(pr, ch): ([Dual; 6], [Dual; 2])| -> f64 {
                pr.iter().zip(wp).map(|(a, w)| a.d * w).sum::<f64>()
                    + ch.iter().zip(wc).map(|(a, w)| a.d * w).sum::<f64>()
            };
            if wanted[0] {
                let mut seed = vec![0.0; np];
                for q in 0..np {
                    seed[q] = 1.0;
                    gp[s * np + q] = contract(Self::eval_dual(d, mat, &seed, &[0.0; N_MATERIALS])?);
                    seed[q] = 0.0;
                }
            }
            if wanted[1] {
                let zero = vec![0.0; np];
                for q in 0..N_MATERIALS {
                    let mut seed = [0.0; N_MATERIALS];
                    seed[q] = 1.0;
                    gm[q] += contract(Self::eval_dual(d, mat, &zero, &seed)?);
                }
            }
        }
        Ok(vec![
            wanted[0]
                .then(|| Tensor::new(args.input_shape(0).clone(), gp))
                .transpose()?,
            wanted[1]
                .then(|| Tensor::new([N_MATERIALS], gm))
                .transpose()?,
        ]
        .into())
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let l = layout(&[args.input_shape(0), args.input_shape(1)])?;
        let pts = args.input(0)?.data();
        let mat = args.input(1)?.data();
        let np = 2 * l.points;
        let mut tp = args.zeros(args.output_shape(0));
        let mut tc = args.zeros(args.output_shape(1));
        let zm = [0.0; N_MATERIALS];
        let tm = tan[1].map_or(&zm[..], |t| t.data());
        for s in 0..l.sections {
            let d = &pts[s * np..(s + 1) * np];
            let zp = vec![0.0; np];
            let sp = tan[0].map_or(&zp[..], |t| &t.data()[s * np..(s + 1) * np]);
            let (pr, ch) = Self::eval_dual(d, mat, sp, tm)?;
            for i in 0..6 {
                tp.data_mut()[6 * s + i] = pr[i].d;
            }
            for i in 0..2 {
                tc.data_mut()[2 * s + i] = ch[i].d;
            }
        }
        Ok(vec![tp, tc].into())
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some("beam.section".into())
    }
}

pub(crate) fn register(r: &mut Registry) -> Result<(), OpError> {
    r.register(
        OpInfo::new(
            NAME,
            "composite cross-section properties [EA, EI_y, EI_z, GJ, rho_A, rho_J] and chamber [A_half, zbar] from a wire-frame",
            Arity::Fixed(vec!["points", "materials"]),
            vec![],
            |_| Ok(Arc::new(BeamSection) as Arc<dyn Operator>),
        )
        .with_outputs(&["props", "chamber"]),
    )
}
