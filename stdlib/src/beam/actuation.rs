//! Actuator loads and input power.
//!
//! `beam.actuator_loads(amplitudes [n_mod], [lags [n_mod]]) -> loads [steps, nodes, 6]`:
//! module `i` (attribute `modules`, flat node pairs `[a_0, b_0, a_1, b_1, ...]`) applies
//! equal and opposite end moments about `axis` (default the height axis `[0, 1, 0]`,
//! bending in the x-z plane): `+m_i(t) axis` at node `b_i` and `-m_i(t) axis` at node
//! `a_i`, with `m_i(t_n) = M_i cos(2π n/steps - φ_i)` at `t_n = n T/steps`, with the
//! phase lags `φ_i` (rad) given as the second input (so a study can vary them, and take
//! their derivatives), or else `φ_i = i φ` (attribute `phase`, default `2π/3`: a wave
//! travelling from module 0 to the last) or the attribute list `phases`. The amplitude of
//! a pressure-driven module is `M_i = 2 p A_half zbar` (from `beam.section`'s `chamber`);
//! tuning factors multiply it upstream. Linear in the amplitudes: the vjp is the
//! transposed sum `M̄_i = Σ_n cos(2π n/steps - φ_i) axis·(F̄[n, b_i] - F̄[n, a_i])`
//! (rotation DOFs), and with respect to a lag
//! `φ̄_i = Σ_n M_i sin(2π n/steps - φ_i) axis·(F̄[n, b_i] - F̄[n, a_i])`.
//!
//! `beam.power(loads [steps, n, 6], velocity [steps, n, 6])`: the instantaneous input
//! power `P_n = Σ_j F_nj v_nj` (for actuator loads this is
//! `Σ_i m_i (ω_{b_i} - ω_{a_i})·axis`, the moment times the relative rotation rate) and its
//! mean over the periodic cycle `P̄ = (1/steps) Σ_n P_n` (the trapezoidal rule on a
//! periodic sample). Outputs (record): `mean []`, `history [steps]`. Bilinear: `F̄ = ḡ v`,
//! `v̄ = ḡ F` with `ḡ_n = h̄_n + P̄̄/steps`.

use eel_runtime::operator::{InputCotangents, OutputTangents, expect_arity};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, DerivArgs, OpError, OpInfo, Operator, Registry, Saved, Shape,
    Tensor, Uses,
};
use std::f64::consts::PI;
use std::sync::Arc;

const LOADS: &str = "beam.actuator_loads";
const POWER: &str = "beam.power";

/// The actuator load operator.
#[derive(Clone, Debug, PartialEq)]
pub struct ActuatorLoads {
    /// Number of beam nodes.
    pub nodes: usize,
    /// Module end nodes `(a_i, b_i)`.
    pub modules: Vec<[usize; 2]>,
    /// Samples per period.
    pub steps: usize,
    /// Phase lag of each module (rad), unless the lags are the second input.
    pub lags: Vec<f64>,
    /// Whether the attribute `phases` was given (then the lags cannot also be an input).
    pub phases_given: bool,
    /// Unit moment axis.
    pub axis: [f64; 3],
}

impl ActuatorLoads {
    /// `cos(2π n/steps - φ_i)`.
    pub fn wave(&self, n: usize, i: usize) -> f64 {
        self.wave_at(n, self.lags[i])
    }

    /// `cos(2π n/steps - φ)`.
    fn wave_at(&self, n: usize, lag: f64) -> f64 {
        (2.0 * PI * n as f64 / self.steps as f64 - lag).cos()
    }

    /// `d/dφ cos(2π n/steps - φ) = sin(2π n/steps - φ)`.
    fn wave_slope(&self, n: usize, lag: f64) -> f64 {
        (2.0 * PI * n as f64 / self.steps as f64 - lag).sin()
    }

    /// The lags of a call: the second input's, or the attributes'.
    fn lags_of<'a>(&'a self, inputs: &[&'a Tensor]) -> &'a [f64] {
        match inputs.get(1) {
            Some(t) => t.data(),
            None => &self.lags,
        }
    }

    /// `Σ_c w axis_c (F̄[n, b, c] - F̄[n, a, c])`: a load cotangent seen by module
    /// (a, b), weighted by `w`.
    fn moment_cot(&self, g: &[f64], n: usize, a: usize, b: usize, w: f64) -> f64 {
        let nd = 6 * self.nodes;
        (0..3)
            .map(|c| w * self.axis[c] * (g[n * nd + 6 * b + 3 + c] - g[n * nd + 6 * a + 3 + c]))
            .sum()
    }

    fn build(a: &eel_runtime::Attrs) -> Result<Self, OpError> {
        let nodes = a.int(LOADS, "nodes")?;
        let steps = a.int(LOADS, "steps")?;
        if nodes < 2 || steps < 2 {
            return Err(OpError::invalid(
                LOADS,
                format!("nodes and steps must be >= 2, got {nodes} and {steps}"),
            ));
        }
        let m = a.ints(LOADS, "modules")?;
        if m.is_empty() || m.len() % 2 != 0 {
            return Err(OpError::invalid(
                LOADS,
                format!("modules must hold node pairs [a0, b0, a1, b1, ...], got {m:?}"),
            ));
        }
        let modules: Vec<[usize; 2]> = m
            .chunks(2)
            .map(|p| {
                if p.iter().all(|&v| v >= 0 && v < nodes) && p[0] != p[1] {
                    Ok([p[0] as usize, p[1] as usize])
                } else {
                    Err(OpError::invalid(
                        LOADS,
                        format!(
                            "module ({}, {}) must join two distinct nodes of 0..{nodes}",
                            p[0], p[1]
                        ),
                    ))
                }
            })
            .collect::<Result<_, _>>()?;
        let ax = a.floats(LOADS, "axis")?;
        let norm = ax.iter().map(|v| v * v).sum::<f64>().sqrt();
        if ax.len() != 3 || !(norm > 0.0 && norm.is_finite()) {
            return Err(OpError::invalid(
                LOADS,
                format!("axis must be a nonzero 3-vector, got {ax:?}"),
            ));
        }
        let phase = a.float(LOADS, "phase")?;
        if !phase.is_finite() {
            return Err(OpError::invalid(
                LOADS,
                format!("phase must be finite, got {phase}"),
            ));
        }
        let given = a.floats(LOADS, "phases")?;
        let lags: Vec<f64> = if given.is_empty() {
            (0..modules.len()).map(|i| i as f64 * phase).collect()
        } else if given.len() != modules.len() {
            return Err(OpError::invalid(
                LOADS,
                format!(
                    "phases must give one lag per module ({}), got {given:?}",
                    modules.len()
                ),
            ));
        } else if let Some(bad) = given.iter().find(|v| !v.is_finite()) {
            return Err(OpError::invalid(
                LOADS,
                format!("phases must be finite, got {bad}"),
            ));
        } else {
            given
        };
        Ok(ActuatorLoads {
            nodes: nodes as usize,
            modules,
            steps: steps as usize,
            lags,
            phases_given: !a.floats(LOADS, "phases")?.is_empty(),
            axis: [ax[0] / norm, ax[1] / norm, ax[2] / norm],
        })
    }
}

impl Operator for ActuatorLoads {
    fn name(&self) -> &str {
        LOADS
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        if inputs.len() == 2 && self.phases_given {
            return Err(OpError::invalid(
                LOADS,
                "the lags are given twice: as the input `lags` and as the attribute `phases`",
            ));
        }
        if inputs.is_empty() || inputs.len() > 2 {
            expect_arity(LOADS, inputs, 1)?;
        }
        for (k, what) in ["amplitudes", "lags"].iter().enumerate().take(inputs.len()) {
            if inputs[k].dims() != [self.modules.len()] {
                return Err(OpError::shape(
                    LOADS,
                    inputs,
                    format!(
                        "{what} must have shape [{}] (one per module)",
                        self.modules.len()
                    ),
                ));
            }
        }
        Ok(vec![Shape::new(&[self.steps, self.nodes, 6])])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        super::check_finite(LOADS, "amplitudes", inputs[0])?;
        if let Some(l) = inputs.get(1) {
            super::check_finite(LOADS, "lags", l)?;
        }
        let amp = inputs[0].data();
        let lags = self.lags_of(inputs);
        let out = outputs[0].data_mut();
        out.fill(0.0);
        let nd = 6 * self.nodes;
        for n in 0..self.steps {
            for (i, &[a, b]) in self.modules.iter().enumerate() {
                let m = amp[i] * self.wave_at(n, lags[i]);
                for c in 0..3 {
                    out[n * nd + 6 * b + 3 + c] += m * self.axis[c];
                    out[n * nd + 6 * a + 3 + c] -= m * self.axis[c];
                }
            }
        }
        Ok(None)
    }

    fn uses(&self, wanted: &[bool]) -> Uses {
        if wanted.len() == 2 {
            // The lags enter nonlinearly: both sweeps read them (and the amplitudes, for
            // a lag's derivative).
            Uses::INPUTS
        } else {
            Uses::NONE
        }
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let g = cot[0].data();
        let lagged = wanted.len() == 2;
        let (amp, lags) = if lagged {
            (args.input(0)?.data(), args.input(1)?.data())
        } else {
            (&[][..], &self.lags[..])
        };
        let nm = self.modules.len();
        let mut damp = vec![0.0; nm];
        let mut dlag = vec![0.0; nm];
        for (i, &[a, b]) in self.modules.iter().enumerate() {
            for n in 0..self.steps {
                damp[i] += self.moment_cot(g, n, a, b, self.wave_at(n, lags[i]));
                if lagged && wanted[1] {
                    let w = amp[i] * self.wave_slope(n, lags[i]);
                    dlag[i] += self.moment_cot(g, n, a, b, w);
                }
            }
        }
        let mut out: InputCotangents =
            vec![wanted[0].then(|| Tensor::new([nm], damp)).transpose()?].into();
        if lagged {
            out.push(wanted[1].then(|| Tensor::new([nm], dlag)).transpose()?);
        }
        Ok(out)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let mut out = args.uninit(args.output_shape(0));
        let o = out.data_mut();
        o.fill(0.0);
        let lagged = tan.len() == 2;
        let (amp, lags) = if lagged {
            (args.input(0)?.data(), args.input(1)?.data())
        } else {
            (&[][..], &self.lags[..])
        };
        let nd = 6 * self.nodes;
        for n in 0..self.steps {
            for (i, &[a, b]) in self.modules.iter().enumerate() {
                // dm = dM cos(θ) + M sin(θ) dφ, θ = 2π n/steps - φ.
                let mut m = 0.0;
                if let Some(t) = tan[0] {
                    m += t.data()[i] * self.wave_at(n, lags[i]);
                }
                if let Some(Some(t)) = tan.get(1) {
                    m += amp[i] * self.wave_slope(n, lags[i]) * t.data()[i];
                }
                for c in 0..3 {
                    o[n * nd + 6 * b + 3 + c] += m * self.axis[c];
                    o[n * nd + 6 * a + 3 + c] -= m * self.axis[c];
                }
            }
        }
        Ok(vec![out].into())
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

/// The input power operator.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Power;

impl Operator for Power {
    fn name(&self) -> &str {
        POWER
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(POWER, inputs, 2)?;
        match (inputs[0].dims(), inputs[1].dims()) {
            ([s, n, 6], b) if b == [*s, *n, 6] && *s >= 1 => {
                Ok(vec![Shape::scalar(), Shape::new(&[*s])])
            }
            _ => Err(OpError::shape(
                POWER,
                inputs,
                "loads and velocity must both have shape [steps, n, 6]",
            )),
        }
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        super::check_finite(POWER, "loads", inputs[0])?;
        super::check_finite(POWER, "velocity", inputs[1])?;
        let s = inputs[0].dims()[0];
        let per = inputs[0].numel() / s;
        let (f, v) = (inputs[0].data(), inputs[1].data());
        let mut mean = 0.0;
        for n in 0..s {
            let p: f64 = (n * per..(n + 1) * per).map(|j| f[j] * v[j]).sum();
            outputs[1].data_mut()[n] = p;
            mean += p;
        }
        outputs[0].data_mut()[0] = mean / s as f64;
        Ok(None)
    }

    fn uses(&self, wanted: &[bool]) -> Uses {
        Uses::partners(wanted)
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let sh = args.input_shape(0);
        let s = sh.dim(0);
        let per = sh.numel() / s;
        let gbar: Vec<f64> = (0..s)
            .map(|n| cot[1].data()[n] + cot[0].data()[0] / s as f64)
            .collect();
        let mut out: InputCotangents = vec![None, None].into();
        for (i, o) in out.iter_mut().enumerate() {
            if !wanted[i] {
                continue;
            }
            let partner = args.input(1 - i)?.data();
            let mut t = args.uninit(sh);
            for (j, x) in t.data_mut().iter_mut().enumerate() {
                *x = gbar[j / per] * partner[j];
            }
            *o = Some(t);
        }
        Ok(out)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let sh = args.input_shape(0);
        let s = sh.dim(0);
        let per = sh.numel() / s;
        let mut hist = vec![0.0; s];
        for i in 0..2 {
            if let Some(t) = tan[i] {
                let partner = args.input(1 - i)?.data();
                for (j, x) in t.data().iter().enumerate() {
                    hist[j / per] += x * partner[j];
                }
            }
        }
        let mean = hist.iter().sum::<f64>() / s as f64;
        Ok(vec![Tensor::scalar(mean), Tensor::new([s], hist)?].into())
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(POWER.into())
    }
}

pub(crate) fn register(r: &mut Registry) -> Result<(), OpError> {
    r.register(OpInfo::new(
        LOADS,
        "equal and opposite sinusoidal end moments of actuator modules, sampled over one period",
        Arity::Optional {
            names: vec!["amplitudes", "lags"],
            required: 1,
        },
        vec![
            AttrSpec::required("nodes", AttrKind::Int),
            AttrSpec::required("modules", AttrKind::Ints),
            AttrSpec::optional("steps", AttrKind::Int, Attr::Int(40)),
            AttrSpec::optional("phase", AttrKind::Float, Attr::Float(2.0 * PI / 3.0)),
            AttrSpec::optional("phases", AttrKind::Floats, Attr::Floats(vec![])),
            AttrSpec::optional("axis", AttrKind::Floats, Attr::Floats(vec![0.0, 1.0, 0.0])),
        ],
        |a| Ok(Arc::new(ActuatorLoads::build(a)?) as Arc<dyn Operator>),
    ))?;
    r.register(
        OpInfo::new(
            POWER,
            "input power F . v over a sampled period: mean and history",
            Arity::Fixed(vec!["loads", "velocity"]),
            vec![],
            |_| Ok(Arc::new(Power) as Arc<dyn Operator>),
        )
        .with_outputs(&["mean", "history"]),
    )
}
