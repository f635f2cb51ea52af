//! `beam.static`: the linear static response of a frame, `K u = f` on the free DOFs
//! (clamped nodes have `u = 0`).
//!
//! Inputs: `nodes [n, 3]`, `props [n_el, 6]` or `[6]`, `loads [n, 6]` (nodal forces and
//! moments, global axes). Output: `u [n, 6]`. Attributes: `elements`, `fixed`, `up`
//! ([`super::FrameSpec`]). `K_ff` is factored by dense Cholesky; a frame that is not
//! supported (singular `K_ff`) is an error.
//!
//! Derivatives (θ: node coordinates and section properties, through `K(θ)`):
//! vjp `λ = K_ff⁻¹ ū_f`, `f̄ = λ`, `θ̄ = -λᵀ (∂K/∂θ) u`; jvp `u̇ = K_ff⁻¹ (ḟ - K̇ u)`.
//! Everything the derivatives read (factor, frame, `u`) is saved state.

use super::element::{Frame, NODE_DOF};
use super::{FrameSpec, check_finite, node_tangent, props_cotangent, props_tangent, restrict};
use crate::numeric::dense::{DenseLlt, Par};
use eel_runtime::operator::{InputCotangents, OutputTangents, expect_arity};
use eel_runtime::{
    Arity, DerivArgs, OpError, OpInfo, Operator, Registry, Saved, Shape, Tensor, Uses,
};
use faer::Mat;
use std::sync::Arc;

const NAME: &str = "beam.static";

/// The static solve operator.
#[derive(Clone, Debug, PartialEq)]
pub struct BeamStatic {
    /// Frame attributes.
    pub spec: FrameSpec,
}

struct State {
    frame: Frame,
    free: Vec<usize>,
    llt: DenseLlt,
    u: Vec<f64>,
}

/// Cholesky of a reduced stiffness, or a clear error.
/// (sequential: the same rounding for any thread count).
pub(crate) fn factor_spd(op: &str, k: &Mat<f64>, what: &str) -> Result<DenseLlt, OpError> {
    DenseLlt::factor(k.as_ref(), Par::Seq).map_err(|_| {
        OpError::numerical(
            op,
            format!(
                "the {n}x{n} {what} is not positive definite: is the frame supported (attribute `fixed`) and connected?",
                n = k.nrows()
            ),
        )
    })
}

impl BeamStatic {
    fn solve(&self, inputs: &[&Tensor]) -> Result<State, OpError> {
        let frame = self.spec.frame(NAME, inputs[0], inputs[1])?;
        check_finite(NAME, "loads", inputs[2])?;
        let n = frame.nodes.len();
        let free = self.spec.free_dofs(NAME, n)?;
        let (k, _) = frame.assemble();
        let llt = factor_spd(NAME, &restrict(&k, &free), "stiffness matrix")?;
        let f: Vec<f64> = free.iter().map(|&d| inputs[2].data()[d]).collect();
        let uf = llt.solve(&f);
        let mut u = vec![0.0; n * NODE_DOF];
        for (i, &d) in free.iter().enumerate() {
            u[d] = uf[i];
        }
        Ok(State {
            frame,
            free,
            llt,
            u,
        })
    }
}

impl Operator for BeamStatic {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(NAME, inputs, 3)?;
        let (n, _) = self.spec.check_shapes(NAME, inputs, inputs[0], inputs[1])?;
        if inputs[2].dims() != [n, 6] {
            return Err(OpError::shape(
                NAME,
                inputs,
                format!("loads must have shape [{n}, 6]"),
            ));
        }
        Ok(vec![Shape::new(&[n, 6])])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let s = self.solve(inputs)?;
        outputs[0].data_mut().copy_from_slice(&s.u);
        Ok(save.then(|| Box::new(s) as Box<dyn std::any::Any + Send + Sync>))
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
        let s = args.saved::<State>()?;
        let ndof = s.frame.ndof();
        let ub: Vec<f64> = s.free.iter().map(|&d| cot[0].data()[d]).collect();
        let lam = s.llt.solve(&ub);
        let mut lam_full = vec![0.0; ndof];
        for (i, &d) in s.free.iter().enumerate() {
            lam_full[d] = lam[i];
        }
        let mut out: InputCotangents = vec![None, None, None].into();
        if wanted[0] || wanted[1] {
            let gk = Mat::from_fn(ndof, ndof, |i, j| -lam_full[i] * s.u[j]);
            let (gn, gp) = s.frame.contract(Some(&gk), None);
            if wanted[0] {
                out[0] = Some(Tensor::new(
                    args.input_shape(0).clone(),
                    gn.into_iter().flatten().collect(),
                )?);
            }
            if wanted[1] {
                out[1] = Some(props_cotangent(&gp, args.input_shape(1))?);
            }
        }
        if wanted[2] {
            out[2] = Some(Tensor::new(args.input_shape(2).clone(), lam_full)?);
        }
        Ok(out)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let s = args.saved::<State>()?;
        let ndof = s.frame.ndof();
        let mut r: Vec<f64> = match tan[2] {
            Some(t) => t.data().to_vec(),
            None => vec![0.0; ndof],
        };
        if tan[0].is_some() || tan[1].is_some() {
            let dn = node_tangent(tan[0], s.frame.nodes.len());
            let dp = props_tangent(tan[1], s.frame.elements.len());
            let (kd, _) = s.frame.tangent(&dn, &dp);
            for i in 0..ndof {
                r[i] -= (0..ndof).map(|j| kd[(i, j)] * s.u[j]).sum::<f64>();
            }
        }
        let rf: Vec<f64> = s.free.iter().map(|&d| r[d]).collect();
        let du = s.llt.solve(&rf);
        let mut out = vec![0.0; ndof];
        for (i, &d) in s.free.iter().enumerate() {
            out[d] = du[i];
        }
        Ok(vec![Tensor::new(args.output_shape(0).clone(), out)?].into())
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

pub(crate) fn register(r: &mut Registry) -> Result<(), OpError> {
    r.register(OpInfo::new(
        NAME,
        "linear static frame response K u = f (3D Euler-Bernoulli, 6 DOF per node)",
        Arity::Fixed(vec!["nodes", "props", "loads"]),
        FrameSpec::attr_specs(),
        |a| {
            let spec = FrameSpec::from_attrs(NAME, a)?;
            Ok(Arc::new(BeamStatic { spec }) as Arc<dyn Operator>)
        },
    ))
}

/// Full-size `K` and the free DOFs of a frame (helper for tests and other operators).
pub fn reduced_stiffness(frame: &Frame, free: &[usize]) -> Mat<f64> {
    let (k, _) = frame.assemble();
    restrict(&k, free)
}
