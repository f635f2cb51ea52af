//! `beam.modes`: natural angular frequencies of a frame, `K φ = ω² M φ` on the free DOFs.
//!
//! Inputs: `nodes [n, 3]`, `props [n_el, 6]` or `[6]`. Output: `omega [count]` (rad/s,
//! increasing), the modes `skip .. skip + count` (`skip = 6` drops the rigid-body modes of
//! a free-free frame). Attributes: `count` (default 6), `skip` (default 0), and the frame
//! attributes `elements`, `fixed`, `up`.
//!
//! Method: Cholesky `M = L Lᵀ`, the symmetric eigenproblem of `L⁻¹ K L⁻ᵀ`, and
//! mass-normalized modes `φ = L⁻ᵀ y` (`φᵀ M φ = 1`).
//!
//! Derivatives (simple eigenvalues): `∂(ω²)/∂θ = φᵀ (∂K/∂θ - ω² ∂M/∂θ) φ` and
//! `∂ω = ∂(ω²) / (2ω)`. A requested frequency that is zero or repeated (relative gap
//! below 1e-8) has no derivative, and asking for one is an error.

use super::element::Frame;
use super::{FrameSpec, node_tangent, props_cotangent, props_tangent, restrict};
use crate::numeric::dense::{DenseLlt, Par, symmetric_eigen};
use eel_runtime::operator::{InputCotangents, OutputTangents, expect_arity};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, DerivArgs, OpError, OpInfo, Operator, Registry, Saved, Shape,
    Tensor, Uses,
};
use faer::Mat;
use std::sync::Arc;

const NAME: &str = "beam.modes";

/// The modal analysis operator.
#[derive(Clone, Debug, PartialEq)]
pub struct BeamModes {
    /// Frame attributes.
    pub spec: FrameSpec,
    /// Number of frequencies returned.
    pub count: usize,
    /// Number of lowest modes skipped.
    pub skip: usize,
}

/// Eigen-solution of a frame.
#[derive(Debug)]
pub struct Modes {
    /// The frame.
    pub frame: Frame,
    /// Free DOFs.
    pub free: Vec<usize>,
    /// All eigenvalues `ω²`, increasing.
    pub lambda: Vec<f64>,
    /// Mass-normalized mode shapes (columns, over the free DOFs).
    pub phi: Mat<f64>,
}

/// Solves the generalized eigenproblem of a frame on its free DOFs.
pub fn solve_modes(op: &str, frame: Frame, free: Vec<usize>) -> Result<Modes, OpError> {
    let (k, m) = frame.assemble();
    let (k, m) = (restrict(&k, &free), restrict(&m, &free));
    let nf = free.len();
    let llt = DenseLlt::factor(m.as_ref(), Par::Seq).map_err(|_| {
        OpError::numerical(op, format!("the {nf}x{nf} mass matrix is not positive definite (rho_A and rho_J must be positive)"))
    })?;
    let l = llt.l();
    // A = L⁻¹ K L⁻ᵀ: solve L X = K, then L Aᵀ = Xᵀ.
    let mut x = k.clone();
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(l, x.as_mut(), Par::Seq);
    let mut a = x.transpose().to_owned();
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(l, a.as_mut(), Par::Seq);
    let a = Mat::from_fn(nf, nf, |i, j| 0.5 * (a[(i, j)] + a[(j, i)]));
    let (lambda, mut phi) = symmetric_eigen(a.as_ref(), Par::Seq)
        .map_err(|_| OpError::numerical(op, "the symmetric eigensolver did not converge"))?;
    faer::linalg::triangular_solve::solve_upper_triangular_in_place(
        l.transpose(),
        phi.as_mut(),
        Par::Seq,
    );
    Ok(Modes {
        frame,
        free,
        lambda,
        phi,
    })
}

impl BeamModes {
    fn selected(&self, m: &Modes) -> Result<(), OpError> {
        if self.skip + self.count > m.lambda.len() {
            return Err(OpError::invalid(
                NAME,
                format!(
                    "skip + count = {} exceeds the {} free DOFs",
                    self.skip + self.count,
                    m.lambda.len()
                ),
            ));
        }
        Ok(())
    }

    /// Errors if mode `j` (absolute index) is zero or repeated.
    fn differentiable(&self, m: &Modes, j: usize) -> Result<(), OpError> {
        let l = m.lambda[j];
        let scale = m.lambda.last().copied().unwrap_or(1.0).abs().max(1e-300);
        let near = |i: usize| (m.lambda[i] - l).abs() <= 1e-8 * l.abs();
        if l <= 1e-10 * scale || (j > 0 && near(j - 1)) || (j + 1 < m.lambda.len() && near(j + 1)) {
            return Err(OpError::numerical(
                NAME,
                format!("frequency {j} (ω² = {l:e}) is zero or repeated: it has no derivative"),
            ));
        }
        Ok(())
    }
}

impl Operator for BeamModes {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(NAME, inputs, 2)?;
        let (n, _) = self.spec.check_shapes(NAME, inputs, inputs[0], inputs[1])?;
        let nf = self.spec.free_dofs(NAME, n)?.len();
        if self.count == 0 || self.skip + self.count > nf {
            return Err(OpError::invalid(
                NAME,
                format!(
                    "count = {} and skip = {} must select modes within the {nf} free DOFs",
                    self.count, self.skip
                ),
            ));
        }
        Ok(vec![Shape::new(&[self.count])])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let frame = self.spec.frame(NAME, inputs[0], inputs[1])?;
        let free = self.spec.free_dofs(NAME, frame.nodes.len())?;
        let m = solve_modes(NAME, frame, free)?;
        self.selected(&m)?;
        for (o, &l) in outputs[0].data_mut().iter_mut().zip(&m.lambda[self.skip..]) {
            *o = l.max(0.0).sqrt();
        }
        Ok(save.then(|| Box::new(m) as Box<dyn std::any::Any + Send + Sync>))
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let m = args.saved::<Modes>()?;
        let nf = m.free.len();
        let mut gk = Mat::zeros(nf, nf);
        let mut gm = Mat::zeros(nf, nf);
        for (c, &w) in cot[0].data().iter().enumerate() {
            if w == 0.0 {
                continue;
            }
            let j = self.skip + c;
            self.differentiable(m, j)?;
            let l = m.lambda[j];
            let s = w / (2.0 * l.sqrt());
            for a in 0..nf {
                for b in 0..nf {
                    let p = m.phi[(a, j)] * m.phi[(b, j)];
                    gk[(a, b)] += s * p;
                    gm[(a, b)] -= s * l * p;
                }
            }
        }
        let ndof = m.frame.ndof();
        let (gn, gp) = m.frame.contract(
            Some(&super::expand(&gk, &m.free, ndof)),
            Some(&super::expand(&gm, &m.free, ndof)),
        );
        let mut out: InputCotangents = vec![None, None].into();
        if wanted[0] {
            out[0] = Some(Tensor::new(
                args.input_shape(0).clone(),
                gn.into_iter().flatten().collect(),
            )?);
        }
        if wanted[1] {
            out[1] = Some(props_cotangent(&gp, args.input_shape(1))?);
        }
        Ok(out)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let m = args.saved::<Modes>()?;
        let dn = node_tangent(tan[0], m.frame.nodes.len());
        let dp = props_tangent(tan[1], m.frame.elements.len());
        let (kd, md) = m.frame.tangent(&dn, &dp);
        let (kd, md) = (restrict(&kd, &m.free), restrict(&md, &m.free));
        let nf = m.free.len();
        let mut out = vec![0.0; self.count];
        for (c, o) in out.iter_mut().enumerate() {
            let j = self.skip + c;
            self.differentiable(m, j)?;
            let l = m.lambda[j];
            let mut s = 0.0;
            for a in 0..nf {
                for b in 0..nf {
                    s += m.phi[(a, j)] * (kd[(a, b)] - l * md[(a, b)]) * m.phi[(b, j)];
                }
            }
            *o = s / (2.0 * l.sqrt());
        }
        Ok(vec![Tensor::new([self.count], out)?].into())
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

pub(crate) fn register(r: &mut Registry) -> Result<(), OpError> {
    let mut attrs = vec![
        AttrSpec::optional("count", AttrKind::Int, Attr::Int(6)),
        AttrSpec::optional("skip", AttrKind::Int, Attr::Int(0)),
    ];
    attrs.extend(FrameSpec::attr_specs());
    r.register(OpInfo::new(
        NAME,
        "natural angular frequencies (rad/s) of a 3D frame, K phi = omega^2 M phi",
        Arity::Fixed(vec!["nodes", "props"]),
        attrs,
        |a| {
            let spec = FrameSpec::from_attrs(NAME, a)?;
            let count = a.int(NAME, "count")?;
            let skip = a.int(NAME, "skip")?;
            if count < 1 || skip < 0 {
                return Err(OpError::invalid(
                    NAME,
                    format!("count must be >= 1 and skip >= 0, got {count} and {skip}"),
                ));
            }
            Ok(Arc::new(BeamModes {
                spec,
                count: count as usize,
                skip: skip as usize,
            }) as Arc<dyn Operator>)
        },
    ))
}
