//! `beam.transient`: the generalized-alpha response of a frame from rest, with its exact
//! discrete adjoint (the transposed recurrence run backward).
//!
//! Inputs: `nodes [n, 3]`, `props [n_el, 6]` or `[6]`, `loads [N+1, n, 6]` (at
//! `t_k = k dt`), `dt []`, `damping [2]` (`[a_K, b_M]`). Outputs (record):
//! `displacement`, `velocity`, `acceleration`, each `[N+1, n, 6]`. Attributes: `rho_inf`
//! (default 0.9) and the frame attributes. Start at rest: `d_0 = v_0 = 0`,
//! `M a_0 = F_0`; then the steps of [`super::dynamics`] (`E1, E2` the Newmark updates,
//! `E3` the balance at the intermediate points), each one solve with the step matrix
//! `S = (1-α_m) M + (1-α_f) γ dt C + (1-α_f) β dt² K` (Cholesky, factored once).
//!
//! Adjoint (`(∂E/∂x)ᵀ λ = x̄`, `θ̄ = -λᵀ ∂E/∂θ`), backward from `λ_{N+1} = 0`:
//!
//! ```text
//! r_d = d̄_n + λ1_{n+1} - α_f K λ3_{n+1}
//! r_v = v̄_n + dt λ1_{n+1} + λ2_{n+1} - α_f C λ3_{n+1}
//! r_a = ā_n + dt² (1/2-β) λ1_{n+1} + dt (1-γ) λ2_{n+1} - α_m M λ3_{n+1}
//! S λ3_n = r_a + dt² β r_d + dt γ r_v,  λ1_n = r_d - (1-α_f) K λ3_n,  λ2_n = r_v - (1-α_f) C λ3_n
//! ```
//!
//! and at `n = 0` `M λ3_0 = r_a`. Then `F̄_n = (1-α_f) λ3_n + α_f λ3_{n+1}` (`F̄_0` adds
//! `λ3_0`), `G_K -= λ3_n (d_{n-α_f} + a_K v_{n-α_f})ᵀ`, `G_M -= λ3_n (a_{n-α_m} +
//! b_M v_{n-α_f})ᵀ` (and `G_M -= λ3_0 a_0ᵀ`), `ā_K -= λ3_nᵀ K v_{n-α_f}`,
//! `b̄_M -= λ3_nᵀ M v_{n-α_f}`, and
//! `dt̄ = Σ_n λ1_nᵀ (v_{n-1} + 2 dt [(1/2-β) a_{n-1} + β a_n]) + λ2_nᵀ ((1-γ) a_{n-1} + γ a_n)`.
//! Forward mode runs the linearized recurrence forward with the same factorizations.

use super::dynamics::GenAlpha;
use super::element::{Frame, NODE_DOF};
use super::{
    FrameSpec, check_finite, expand, node_tangent, props_cotangent, props_tangent, restrict,
};
use crate::numeric::dense::{DenseLlt, Par};
use eel_runtime::operator::{InputCotangents, OutputTangents, expect_arity};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, DerivArgs, OpError, OpInfo, Operator, Registry, Saved, Shape,
    Tensor, Uses,
};
use faer::Mat;
use std::sync::Arc;

const NAME: &str = "beam.transient";

/// The transient operator.
#[derive(Clone, Debug, PartialEq)]
pub struct BeamTransient {
    /// Frame attributes.
    pub spec: FrameSpec,
    /// Spectral radius at infinity.
    pub rho_inf: f64,
}

struct State {
    frame: Frame,
    free: Vec<usize>,
    k: Mat<f64>,
    m: Mat<f64>,
    c: Mat<f64>,
    s: DenseLlt,
    ml: DenseLlt,
    ga: GenAlpha,
    dt: f64,
    a_k: f64,
    b_m: f64,
    d: Vec<Vec<f64>>,
    v: Vec<Vec<f64>>,
    a: Vec<Vec<f64>>,
}

fn mv(a: &Mat<f64>, x: &[f64]) -> Vec<f64> {
    (0..a.nrows())
        .map(|i| (0..a.ncols()).map(|j| a[(i, j)] * x[j]).sum())
        .collect()
}

fn lin(a: f64, x: &[f64], b: f64, y: &[f64]) -> Vec<f64> {
    x.iter().zip(y).map(|(p, q)| a * p + b * q).collect()
}

fn dot(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(p, q)| p * q).sum()
}

impl State {
    /// One step of the (tangent) recurrence: `prev` state, `f_a` the balance's right-hand
    /// side at the intermediate point, `extra_d`, `extra_v` additive predictor terms.
    fn step(
        &self,
        prev: (&[f64], &[f64], &[f64]),
        f_a: &[f64],
        extra: Option<(&[f64], &[f64])>,
    ) -> [Vec<f64>; 3] {
        let GenAlpha {
            am,
            af,
            gamma,
            beta,
        } = self.ga;
        let dt = self.dt;
        let (d0, v0, a0) = prev;
        let nf = d0.len();
        let mut dp: Vec<f64> = (0..nf)
            .map(|i| d0[i] + dt * v0[i] + dt * dt * (0.5 - beta) * a0[i])
            .collect();
        let mut vp: Vec<f64> = (0..nf)
            .map(|i| v0[i] + dt * (1.0 - gamma) * a0[i])
            .collect();
        if let Some((ed, ev)) = extra {
            for i in 0..nf {
                dp[i] += ed[i];
                vp[i] += ev[i];
            }
        }
        let ma = mv(&self.m, a0);
        let cv = mv(&self.c, &lin(1.0 - af, &vp, af, v0));
        let kd = mv(&self.k, &lin(1.0 - af, &dp, af, d0));
        let rhs: Vec<f64> = (0..nf)
            .map(|i| f_a[i] - am * ma[i] - cv[i] - kd[i])
            .collect();
        let a1 = self.s.solve(&rhs);
        [
            (0..nf).map(|i| dp[i] + dt * dt * beta * a1[i]).collect(),
            (0..nf).map(|i| vp[i] + dt * gamma * a1[i]).collect(),
            a1,
        ]
    }
}

fn gather(data: &[f64], free: &[usize], steps: usize, n: usize) -> Vec<Vec<f64>> {
    (0..steps)
        .map(|s| free.iter().map(|&d| data[s * n * NODE_DOF + d]).collect())
        .collect()
}

fn scatter(h: &[Vec<f64>], free: &[usize], n: usize, out: &mut [f64]) {
    out.fill(0.0);
    for (s, row) in h.iter().enumerate() {
        for (i, &d) in free.iter().enumerate() {
            out[s * n * NODE_DOF + d] = row[i];
        }
    }
}

impl BeamTransient {
    fn run(&self, inputs: &[&Tensor]) -> Result<State, OpError> {
        let frame = self.spec.frame(NAME, inputs[0], inputs[1])?;
        check_finite(NAME, "loads", inputs[2])?;
        let dt = inputs[3].data()[0];
        if !(dt > 0.0 && dt.is_finite()) {
            return Err(OpError::invalid(
                NAME,
                format!("the time step must be positive and finite, got {dt}"),
            ));
        }
        let dmp = inputs[4].data();
        if !dmp.iter().all(|v| *v >= 0.0 && v.is_finite()) {
            return Err(OpError::invalid(
                NAME,
                format!("damping [a_K, b_M] must be non-negative and finite, got {dmp:?}"),
            ));
        }
        let (a_k, b_m) = (dmp[0], dmp[1]);
        let ga = GenAlpha::new(self.rho_inf).map_err(|e| e.at(NAME))?;
        let n = frame.nodes.len();
        let free = self.spec.free_dofs(NAME, n)?;
        let (k, m) = frame.assemble();
        let (k, m) = (restrict(&k, &free), restrict(&m, &free));
        let nf = free.len();
        let c = Mat::from_fn(nf, nf, |i, j| a_k * k[(i, j)] + b_m * m[(i, j)]);
        let s = Mat::from_fn(nf, nf, |i, j| {
            (1.0 - ga.am) * m[(i, j)]
                + (1.0 - ga.af) * (ga.gamma * dt * c[(i, j)] + ga.beta * dt * dt * k[(i, j)])
        });
        let not_pd = |what: &str| {
            OpError::numerical(
                NAME,
                format!("the {nf}x{nf} {what} is not positive definite"),
            )
        };
        let s = DenseLlt::factor(s.as_ref(), Par::Seq).map_err(|_| not_pd("step matrix"))?;
        let ml = DenseLlt::factor(m.as_ref(), Par::Seq).map_err(|_| not_pd("mass matrix"))?;
        let steps = inputs[2].dims()[0];
        let f = gather(inputs[2].data(), &free, steps, n);
        let mut st = State {
            frame,
            free,
            k,
            m,
            c,
            s,
            ml,
            ga,
            dt,
            a_k,
            b_m,
            d: vec![],
            v: vec![],
            a: vec![],
        };
        st.d.push(vec![0.0; nf]);
        st.v.push(vec![0.0; nf]);
        st.a.push(st.ml.solve(&f[0]));
        for k in 1..steps {
            let fa = lin(1.0 - ga.af, &f[k], ga.af, &f[k - 1]);
            let [d, v, a] = st.step((&st.d[k - 1], &st.v[k - 1], &st.a[k - 1]), &fa, None);
            st.d.push(d);
            st.v.push(v);
            st.a.push(a);
        }
        Ok(st)
    }
}

impl Operator for BeamTransient {
    fn name(&self) -> &str {
        NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(NAME, inputs, 5)?;
        let (n, _) = self.spec.check_shapes(NAME, inputs, inputs[0], inputs[1])?;
        let steps = match inputs[2].dims() {
            [s, nn, 6] if *nn == n && *s >= 1 => *s,
            _ => {
                return Err(OpError::shape(
                    NAME,
                    inputs,
                    format!("loads must have shape [steps + 1, {n}, 6]"),
                ));
            }
        };
        if inputs[3].numel() != 1 || inputs[3].rank() > 1 {
            return Err(OpError::shape(NAME, inputs, "dt must be a scalar"));
        }
        if inputs[4].dims() != [2] {
            return Err(OpError::shape(
                NAME,
                inputs,
                "damping must have shape [2] ([a_K, b_M])",
            ));
        }
        let s = Shape::new(&[steps, n, 6]);
        Ok(vec![s.clone(), s.clone(), s])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let st = self.run(inputs)?;
        let n = st.frame.nodes.len();
        scatter(&st.d, &st.free, n, outputs[0].data_mut());
        scatter(&st.v, &st.free, n, outputs[1].data_mut());
        scatter(&st.a, &st.free, n, outputs[2].data_mut());
        Ok(save.then(|| Box::new(st) as Box<dyn std::any::Any + Send + Sync>))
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
        let st = args.saved::<State>()?;
        let GenAlpha {
            am,
            af,
            gamma,
            beta,
        } = st.ga;
        let dt = st.dt;
        let n = st.frame.nodes.len();
        let nf = st.free.len();
        let steps = st.d.len();
        let db = gather(cot[0].data(), &st.free, steps, n);
        let vb = gather(cot[1].data(), &st.free, steps, n);
        let ab = gather(cot[2].data(), &st.free, steps, n);
        let zero = vec![0.0; nf];
        let (mut l1n, mut l2n, mut l3n) = (zero.clone(), zero.clone(), zero.clone());
        let mut l3 = vec![zero.clone(); steps];
        let mut gk = Mat::zeros(nf, nf);
        let mut gm = Mat::zeros(nf, nf);
        let (mut g_ak, mut g_bm, mut g_dt) = (0.0, 0.0, 0.0);
        for k in (0..steps).rev() {
            let kl = mv(&st.k, &l3n);
            let cl = mv(&st.c, &l3n);
            let ml = mv(&st.m, &l3n);
            let rd: Vec<f64> = (0..nf).map(|i| db[k][i] + l1n[i] - af * kl[i]).collect();
            let rv: Vec<f64> = (0..nf)
                .map(|i| vb[k][i] + dt * l1n[i] + l2n[i] - af * cl[i])
                .collect();
            let ra: Vec<f64> = (0..nf)
                .map(|i| {
                    ab[k][i] + dt * dt * (0.5 - beta) * l1n[i] + dt * (1.0 - gamma) * l2n[i]
                        - am * ml[i]
                })
                .collect();
            if k == 0 {
                let lam = st.ml.solve(&ra);
                for i in 0..nf {
                    for j in 0..nf {
                        gm[(i, j)] -= lam[i] * st.a[0][j];
                    }
                }
                l3[0] = lam;
                break;
            }
            let rhs: Vec<f64> = (0..nf)
                .map(|i| ra[i] + dt * dt * beta * rd[i] + dt * gamma * rv[i])
                .collect();
            let lam3 = st.s.solve(&rhs);
            let kl = mv(&st.k, &lam3);
            let cl = mv(&st.c, &lam3);
            let lam1: Vec<f64> = (0..nf).map(|i| rd[i] - (1.0 - af) * kl[i]).collect();
            let lam2: Vec<f64> = (0..nf).map(|i| rv[i] - (1.0 - af) * cl[i]).collect();
            // Parameter terms of step k (from k-1).
            let dmid = lin(1.0 - af, &st.d[k], af, &st.d[k - 1]);
            let vmid = lin(1.0 - af, &st.v[k], af, &st.v[k - 1]);
            let amid = lin(1.0 - am, &st.a[k], am, &st.a[k - 1]);
            for i in 0..nf {
                for j in 0..nf {
                    gk[(i, j)] -= lam3[i] * (dmid[j] + st.a_k * vmid[j]);
                    gm[(i, j)] -= lam3[i] * (amid[j] + st.b_m * vmid[j]);
                }
            }
            g_ak -= dot(&lam3, &mv(&st.k, &vmid));
            g_bm -= dot(&lam3, &mv(&st.m, &vmid));
            for i in 0..nf {
                let e1 =
                    st.v[k - 1][i] + 2.0 * dt * ((0.5 - beta) * st.a[k - 1][i] + beta * st.a[k][i]);
                let e2 = (1.0 - gamma) * st.a[k - 1][i] + gamma * st.a[k][i];
                g_dt += lam1[i] * e1 + lam2[i] * e2;
            }
            l3[k] = lam3.clone();
            (l1n, l2n, l3n) = (lam1, lam2, lam3);
        }
        let mut out: InputCotangents = vec![None, None, None, None, None].into();
        if wanted[0] || wanted[1] {
            let nd = st.frame.ndof();
            let (gn, gp) = st.frame.contract(
                Some(&expand(&gk, &st.free, nd)),
                Some(&expand(&gm, &st.free, nd)),
            );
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
            let fb: Vec<Vec<f64>> = (0..steps)
                .map(|k| {
                    (0..nf)
                        .map(|i| {
                            let own = if k == 0 {
                                l3[0][i]
                            } else {
                                (1.0 - af) * l3[k][i]
                            };
                            own + if k + 1 < steps {
                                af * l3[k + 1][i]
                            } else {
                                0.0
                            }
                        })
                        .collect()
                })
                .collect();
            let mut t = args.uninit(args.input_shape(2));
            scatter(&fb, &st.free, n, t.data_mut());
            out[2] = Some(t);
        }
        if wanted[3] {
            out[3] = Some(Tensor::new(args.input_shape(3).clone(), vec![g_dt])?);
        }
        if wanted[4] {
            out[4] = Some(Tensor::new([2], vec![g_ak, g_bm])?);
        }
        Ok(out)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let st = args.saved::<State>()?;
        let GenAlpha {
            am,
            af,
            gamma,
            beta,
        } = st.ga;
        let dt = st.dt;
        let n = st.frame.nodes.len();
        let nf = st.free.len();
        let steps = st.d.len();
        let (kd, md) = if tan[0].is_some() || tan[1].is_some() {
            let (kd, md) = st.frame.tangent(
                &node_tangent(tan[0], n),
                &props_tangent(tan[1], st.frame.elements.len()),
            );
            (restrict(&kd, &st.free), restrict(&md, &st.free))
        } else {
            (Mat::zeros(nf, nf), Mat::zeros(nf, nf))
        };
        let fd = tan[2].map_or_else(
            || vec![vec![0.0; nf]; steps],
            |t| gather(t.data(), &st.free, steps, n),
        );
        let dtd = tan[3].map_or(0.0, |t| t.data()[0]);
        let (akd, bmd) = tan[4].map_or((0.0, 0.0), |t| (t.data()[0], t.data()[1]));
        // Ċ = ȧ_K K + a_K K̇ + ḃ_M M + b_M Ṁ.
        let cd = Mat::from_fn(nf, nf, |i, j| {
            akd * st.k[(i, j)] + st.a_k * kd[(i, j)] + bmd * st.m[(i, j)] + st.b_m * md[(i, j)]
        });
        let (mut dd, mut vd, mut ad) = (vec![vec![0.0; nf]], vec![vec![0.0; nf]], vec![]);
        let r0: Vec<f64> = (0..nf).map(|i| fd[0][i] - mv(&md, &st.a[0])[i]).collect();
        ad.push(st.ml.solve(&r0));
        for k in 1..steps {
            let dmid = lin(1.0 - af, &st.d[k], af, &st.d[k - 1]);
            let vmid = lin(1.0 - af, &st.v[k], af, &st.v[k - 1]);
            let amid = lin(1.0 - am, &st.a[k], am, &st.a[k - 1]);
            let (kdd, cdv, mda) = (mv(&kd, &dmid), mv(&cd, &vmid), mv(&md, &amid));
            let fa: Vec<f64> = (0..nf)
                .map(|i| (1.0 - af) * fd[k][i] + af * fd[k - 1][i] - kdd[i] - cdv[i] - mda[i])
                .collect();
            let ed: Vec<f64> = (0..nf)
                .map(|i| {
                    dtd * (st.v[k - 1][i]
                        + 2.0 * dt * ((0.5 - beta) * st.a[k - 1][i] + beta * st.a[k][i]))
                })
                .collect();
            let ev: Vec<f64> = (0..nf)
                .map(|i| dtd * ((1.0 - gamma) * st.a[k - 1][i] + gamma * st.a[k][i]))
                .collect();
            let [d, v, a] = st.step((&dd[k - 1], &vd[k - 1], &ad[k - 1]), &fa, Some((&ed, &ev)));
            dd.push(d);
            vd.push(v);
            ad.push(a);
        }
        let mut out = OutputTangents::new();
        for h in [&dd, &vd, &ad] {
            let mut t = args.uninit(args.output_shape(0));
            scatter(h, &st.free, n, t.data_mut());
            out.push(t);
        }
        Ok(out)
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

pub(crate) fn register(r: &mut Registry) -> Result<(), OpError> {
    let mut attrs = vec![AttrSpec::optional(
        "rho_inf",
        AttrKind::Float,
        Attr::Float(0.9),
    )];
    attrs.extend(FrameSpec::attr_specs());
    r.register(
        OpInfo::new(
            NAME,
            "generalized-alpha response of a 3D frame from rest under time-dependent nodal loads",
            Arity::Fixed(vec!["nodes", "props", "loads", "dt", "damping"]),
            attrs,
            |a| {
                let spec = FrameSpec::from_attrs(NAME, a)?;
                let rho_inf = a.float(NAME, "rho_inf")?;
                GenAlpha::new(rho_inf).map_err(|e| e.at(NAME))?;
                Ok(Arc::new(BeamTransient { spec, rho_inf }) as Arc<dyn Operator>)
            },
        )
        .with_outputs(&["displacement", "velocity", "acceleration"]),
    )
}
