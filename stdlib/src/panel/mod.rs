//! Unsteady source–doublet panel method (Dirichlet formulation) with a Kutta condition,
//! a prescribed wake, unsteady Bernoulli pressure and Thwaites skin friction: the fluid
//! model of the eel robot (PHYSICS.md §3–4). Forces and moments with an exact adjoint
//! through every time step. Full documentation: `docs/stdlib-panel.md`.
//!
//! # Layout
//! Nodes `[steps, n_around + 1, n_along, 3]` (steady: `[n_around + 1, n_along, 3]`); node
//! row `i = n_around` repeats row `i = 0` (closed around). Panel `(i, j)` has vertices
//! `X[i,j], X[i+1,j], X[i+1,j+1], X[i,j+1]`; its normal `(X[i+1,j+1] - X[i,j]) ×
//! (X[i,j+1] - X[i+1,j])` must point into the fluid (checked by the enclosed volume).
//! For a lifting body row `i = 0` is the trailing edge.
//!
//! # Equations
//! Perturbation potential zero inside the body; `n` outward; `V_kin = -(U x̂ + v_mesh)`;
//! `σ = -n·V_kin`; for each collocation point (panel centroid)
//! `Σ_j μ_j Ω_ij/4π - Σ_j σ_j I_ij/4π + Σ_w μ_w Ω_iw/4π = 0` with the solid angle `Ω`
//! and source integral `I` of [`kernel`] (self term `Ω_ii = -2π`). Kutta (Morino): the
//! newest wake row has `μ_w = μ_{n_around - 1, j} - μ_{0, j}`. Wake: line 0 the trailing
//! edge `T(n)`, line `k` `T(n - k + 1) - (k - 1 + f) U dt x̂`, row `k` frozen at the Kutta
//! value of step `n - k`. Surface velocity `Q = V_kin,t + ∇_s μ` (weighted least squares
//! over the four neighbours), `p - p∞ = ρ(½|V_kin|² - ½|Q|² - dμ/dt)` (backward
//! difference of order `dmu_order`, 0 at the first step), pressure force `-Σ (p - p∞) A n`; Thwaites friction
//! `½ ρ U_e² C_f A Q/|Q|` along each strip `j` from the stagnation panel toward both
//! ends of the around index. Net force `f_inv F_p + f_fric F_f`.
//!
//! # Adjoint
//! Reverse over the steps: the O(N) parts are recorded on a tape ([`crate::numeric::Var`]); the
//! dense matrix and its LU are recomputed per step (memory O(N²) for one step plus O(N)
//! per step for the stored doublet strengths); the O(N²) pair derivatives are
//! hand-written ([`kernel::influence_rev`]).

pub mod kernel;
pub mod mesh;
pub mod solver;
pub mod vtk;

/// Errors of the panel method: the standard library's shared
/// [`crate::error::PhysicsError`]. A mesh that does not define a body (degenerate panels,
/// inward normals, collapsed volume, collinear neighbours) is invalid input; a singular
/// influence matrix or a non-finite result is a numerical failure.
pub type PanelError = crate::error::PhysicsError;

/// Results of the panel method.
pub type PanelResult<T> = Result<T, PanelError>;

use eel_runtime::operator::{InputCotangents, expect_arity};
use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, AttrUnit, Attrs, DerivArgs, Dim, OpError, OpInfo, Operator,
    Registry, Saved, Shape, Tensor, Uses,
};
use solver::{Config, OutputBars, Problem, Solution};
use std::sync::Arc;

/// Attributes shared by both operators.
fn common_attrs() -> Vec<AttrSpec> {
    vec![
        AttrSpec::optional("lifting", AttrKind::Bool, Attr::Bool(true)),
        AttrSpec::optional("rho", AttrKind::Float, Attr::Float(1000.0))
            .with_unit(AttrUnit::Is(Dim::DENSITY)),
        AttrSpec::optional("nu", AttrKind::Float, Attr::Float(1.002e-6))
            .with_unit(AttrUnit::Is(Dim::AREA.mul(Dim::HERTZ))),
        AttrSpec::optional("far_field", AttrKind::Float, Attr::Float(6.0)),
        AttrSpec::optional("friction", AttrKind::Bool, Attr::Bool(false)),
        AttrSpec::optional(
            "moment_ref",
            AttrKind::Floats,
            Attr::Floats(vec![0.0, 0.0, 0.0]),
        ),
        AttrSpec::optional("vtk", AttrKind::Str, Attr::Str(String::new())),
        AttrSpec::optional("lu_memory_mb", AttrKind::Int, Attr::Int(512)),
        AttrSpec::optional("friction_velocity", AttrKind::Str, Attr::Str("edge".into())),
        AttrSpec::optional("stagnation_blend", AttrKind::Float, Attr::Float(0.02)),
        AttrSpec::optional("stagnation", AttrKind::Str, Attr::Str("slowest".into())),
    ]
}

fn base_config(op: &str, a: &Attrs) -> Result<(Config, String), OpError> {
    let mr = a.floats(op, "moment_ref")?;
    if mr.len() != 3 {
        return Err(OpError::invalid(
            op,
            format!("moment_ref must have 3 values, got {}", mr.len()),
        ));
    }
    let mut cfg = Config {
        lifting: a.bool(op, "lifting")?,
        rho: a.float(op, "rho")?,
        nu: a.float(op, "nu")?,
        far: a.float(op, "far_field")?,
        wake_rows: 0,
        first_wake: 0.25,
        steady_wake: None,
        friction: a.bool(op, "friction")?,
        friction_kinematic: match a.str(op, "friction_velocity")? {
            "edge" => false,
            "kinematic" => true,
            other => {
                return Err(OpError::invalid(
                    op,
                    format!("friction_velocity must be \"edge\" or \"kinematic\", got \"{other}\""),
                ));
            }
        },
        stagnation_blend: a.float(op, "stagnation_blend")?,
        stagnation_nose: match a.str(op, "stagnation")? {
            "slowest" => false,
            "nose" => true,
            other => {
                return Err(OpError::invalid(
                    op,
                    format!("stagnation must be \"slowest\" or \"nose\", got \"{other}\""),
                ));
            }
        },
        average_steps: 0,
        moment_ref: [mr[0], mr[1], mr[2]],
        lu_budget: 0,
        dmu_order: 1,
    };
    let mb = a.int(op, "lu_memory_mb")?;
    if mb < 0 {
        return Err(OpError::invalid(
            op,
            format!("lu_memory_mb must be >= 0, got {mb}"),
        ));
    }
    cfg.lu_budget = (mb as usize).saturating_mul(1 << 20);
    if !(cfg.stagnation_blend >= 0.0 && cfg.stagnation_blend.is_finite()) {
        return Err(OpError::invalid(
            op,
            format!(
                "stagnation_blend must be >= 0 and finite, got {}",
                cfg.stagnation_blend
            ),
        ));
    }
    for (name, v) in [("rho", cfg.rho), ("nu", cfg.nu)] {
        if !(v > 0.0 && v.is_finite()) {
            return Err(OpError::invalid(
                op,
                format!("{name} must be positive and finite, got {v}"),
            ));
        }
    }
    if !cfg.far.is_finite() {
        return Err(OpError::invalid(op, "far_field must be finite"));
    }
    Ok((cfg, a.str(op, "vtk")?.to_string()))
}

/// Checks a node tensor shape `[.., n_around + 1, n_along, 3]` and returns
/// `(n_around, n_along)`.
fn grid_of(op: &str, shapes: &[&Shape], s: &Shape, lead: usize) -> Result<(usize, usize), OpError> {
    let d = s.dims();
    if d.len() != lead + 3 || d[lead + 2] != 3 || d[lead] < 4 || d[lead + 1] < 3 {
        return Err(OpError::shape(
            op,
            shapes,
            format!(
                "nodes must be {}[n_around + 1, n_along, 3] with n_around >= 3 and n_along >= 3",
                if lead == 1 { "[steps, ..] " } else { "" }
            ),
        ));
    }
    Ok((d[lead] - 1, d[lead + 1]))
}

fn scalar_input(op: &str, shapes: &[&Shape], i: usize, name: &str) -> Result<(), OpError> {
    if !shapes[i].is_scalar() && shapes[i].numel() != 1 {
        return Err(OpError::shape(
            op,
            shapes,
            format!("{name} must be a scalar"),
        ));
    }
    Ok(())
}

fn v3(t: &[f64; 3]) -> [f64; 3] {
    *t
}

/// `panel.unsteady`: the unsteady solve over a sequence of body meshes.
///
/// Inputs: `nodes [steps, n_around + 1, n_along, 3]`, `velocities` (same shape),
/// `speed`, `dt`, `inviscid_scale`, `friction_scale` (scalars). Outputs: `force`,
/// `moment` `[steps, 3]`, and the means over the last `average_steps` steps
/// `mean_force`, `mean_moment`, `mean_pressure`, `mean_friction` `[3]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Unsteady {
    cfg: Config,
    vtk: String,
}

impl Unsteady {
    const NAME: &'static str = "panel.unsteady";

    /// An unsteady solve with the given settings (`average_steps = 0`: half the steps).
    pub fn new(cfg: Config) -> Self {
        Unsteady {
            cfg,
            vtk: String::new(),
        }
    }

    fn problem<'a>(&self, inputs: &[&'a Tensor]) -> Problem<'a> {
        let d = inputs[0].dims();
        Problem {
            ni: d[1] - 1,
            nj: d[2],
            steps: d[0],
            nodes: inputs[0].data(),
            vel: inputs[1].data(),
            speed: inputs[2].data()[0],
            dt: inputs[3].data()[0],
            f_inv: inputs[4].data()[0],
            f_fric: inputs[5].data()[0],
        }
    }

    fn window(&self, steps: usize) -> usize {
        let k = if self.cfg.average_steps == 0 {
            steps / 2
        } else {
            self.cfg.average_steps
        };
        k.clamp(1, steps)
    }
}

fn mean(v: &[[f64; 3]], k: usize) -> [f64; 3] {
    let mut m = [0.0; 3];
    for x in &v[v.len() - k..] {
        for d in 0..3 {
            m[d] += x[d] / k as f64;
        }
    }
    m
}

impl Operator for Unsteady {
    fn name(&self) -> &str {
        Self::NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(Self::NAME, inputs, 6)?;
        grid_of(Self::NAME, inputs, inputs[0], 1)?;
        if inputs[1] != inputs[0] {
            return Err(OpError::shape(
                Self::NAME,
                inputs,
                "velocities must have the shape of nodes",
            ));
        }
        for (i, name) in [
            (2, "speed"),
            (3, "dt"),
            (4, "inviscid_scale"),
            (5, "friction_scale"),
        ] {
            scalar_input(Self::NAME, inputs, i, name)?;
        }
        let s = inputs[0].dim(0);
        if self.cfg.average_steps > s {
            return Err(OpError::invalid(
                Self::NAME,
                format!(
                    "average_steps {} exceeds the {s} steps",
                    self.cfg.average_steps
                ),
            ));
        }
        Ok(vec![
            Shape::new(&[s, 3]),
            Shape::new(&[s, 3]),
            Shape::new(&[3]),
            Shape::new(&[3]),
            Shape::new(&[3]),
            Shape::new(&[3]),
        ])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let p = self.problem(inputs);
        let keep = !self.vtk.is_empty();
        let sol = solver::solve(&self.cfg, &p, keep, save).map_err(|e| e.at(Self::NAME))?;
        if keep {
            vtk::write(&self.vtk, p.ni, p.nj, p.nodes, &sol).map_err(|e| e.at(Self::NAME))?;
        }
        let k = self.window(p.steps);
        write_steps(&mut outputs[0], &sol.force);
        write_steps(&mut outputs[1], &sol.moment);
        outputs[2].data_mut().copy_from_slice(&mean(&sol.force, k));
        outputs[3].data_mut().copy_from_slice(&mean(&sol.moment, k));
        outputs[4]
            .data_mut()
            .copy_from_slice(&mean(&sol.pressure, k));
        outputs[5]
            .data_mut()
            .copy_from_slice(&mean(&sol.friction, k));
        Ok(save.then(|| Box::new(strip(sol)) as Box<dyn std::any::Any + Send + Sync>))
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
        let sol = args.saved::<Solution>()?;
        let inputs: Vec<&Tensor> = (0..6).map(|i| args.input(i)).collect::<Result<_, _>>()?;
        let p = self.problem(&inputs);
        let k = self.window(p.steps);
        let s = p.steps;
        let mut bars = OutputBars {
            force: steps_of(&cot[0]),
            moment: steps_of(&cot[1]),
            pressure: vec![[0.0; 3]; s],
            friction: vec![[0.0; 3]; s],
        };
        for n in s - k..s {
            for d in 0..3 {
                bars.force[n][d] += cot[2].data()[d] / k as f64;
                bars.moment[n][d] += cot[3].data()[d] / k as f64;
                bars.pressure[n][d] += cot[4].data()[d] / k as f64;
                bars.friction[n][d] += cot[5].data()[d] / k as f64;
            }
        }
        let g = solver::adjoint(&self.cfg, &p, sol, &bars).map_err(|e| e.at(Self::NAME))?;
        let sh = |i: usize| args.input_shape(i).clone();
        let out: Vec<Option<Tensor>> = vec![
            wanted[0].then(|| Tensor::new(sh(0), g.nodes)).transpose()?,
            wanted[1].then(|| Tensor::new(sh(1), g.vel)).transpose()?,
            wanted[2]
                .then(|| Tensor::new(sh(2), vec![g.speed]))
                .transpose()?,
            wanted[3]
                .then(|| Tensor::new(sh(3), vec![g.dt]))
                .transpose()?,
            wanted[4]
                .then(|| Tensor::new(sh(4), vec![g.f_inv]))
                .transpose()?,
            wanted[5]
                .then(|| Tensor::new(sh(5), vec![g.f_fric]))
                .transpose()?,
        ];
        Ok(out.into())
    }
}

/// Keeps only what the adjoint reads (the doublet strengths and the factorizations).
fn strip(sol: Solution) -> Solution {
    Solution {
        mu: sol.mu,
        lu: sol.lu,
        ..Default::default()
    }
}

fn write_steps(t: &mut Tensor, v: &[[f64; 3]]) {
    for (c, x) in t.data_mut().chunks_exact_mut(3).zip(v) {
        c.copy_from_slice(&v3(x));
    }
}

fn steps_of(t: &Tensor) -> Vec<[f64; 3]> {
    t.data()
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect()
}

/// `panel.steady`: a steady solve on one mesh with a flat wake (lifting bodies).
///
/// Inputs: `nodes [n_around + 1, n_along, 3]`, `speed`. Outputs: `force`, `moment`,
/// `pressure`, `friction` (`[3]` each).
#[derive(Clone, Debug, PartialEq)]
pub struct Steady {
    cfg: Config,
    vtk: String,
}

impl Steady {
    const NAME: &'static str = "panel.steady";

    /// A steady solve (`cfg.steady_wake` is the wake length).
    pub fn new(cfg: Config) -> Self {
        Steady {
            cfg,
            vtk: String::new(),
        }
    }

    fn problem<'a>(&self, inputs: &[&'a Tensor], zeros: &'a [f64]) -> Problem<'a> {
        let d = inputs[0].dims();
        Problem {
            ni: d[0] - 1,
            nj: d[1],
            steps: 1,
            nodes: inputs[0].data(),
            vel: zeros,
            speed: inputs[1].data()[0],
            dt: 1.0,
            f_inv: 1.0,
            f_fric: 1.0,
        }
    }
}

impl Operator for Steady {
    fn name(&self) -> &str {
        Self::NAME
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(Self::NAME, inputs, 2)?;
        grid_of(Self::NAME, inputs, inputs[0], 0)?;
        scalar_input(Self::NAME, inputs, 1, "speed")?;
        Ok(vec![Shape::new(&[3]); 4])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let zeros = vec![0.0; inputs[0].numel()];
        let p = self.problem(inputs, &zeros);
        let keep = !self.vtk.is_empty();
        let sol = solver::solve(&self.cfg, &p, keep, save).map_err(|e| e.at(Self::NAME))?;
        if keep {
            vtk::write(&self.vtk, p.ni, p.nj, p.nodes, &sol).map_err(|e| e.at(Self::NAME))?;
        }
        outputs[0].data_mut().copy_from_slice(&sol.force[0]);
        outputs[1].data_mut().copy_from_slice(&sol.moment[0]);
        outputs[2].data_mut().copy_from_slice(&sol.pressure[0]);
        outputs[3].data_mut().copy_from_slice(&sol.friction[0]);
        Ok(save.then(|| Box::new(strip(sol)) as Box<dyn std::any::Any + Send + Sync>))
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
        let sol = args.saved::<Solution>()?;
        let inputs: Vec<&Tensor> = (0..2).map(|i| args.input(i)).collect::<Result<_, _>>()?;
        let zeros = vec![0.0; inputs[0].numel()];
        let p = self.problem(&inputs, &zeros);
        let bars = OutputBars {
            force: steps_of(&cot[0]),
            moment: steps_of(&cot[1]),
            pressure: steps_of(&cot[2]),
            friction: steps_of(&cot[3]),
        };
        let g = solver::adjoint(&self.cfg, &p, sol, &bars).map_err(|e| e.at(Self::NAME))?;
        let out: Vec<Option<Tensor>> = vec![
            wanted[0]
                .then(|| Tensor::new(args.input_shape(0).clone(), g.nodes))
                .transpose()?,
            wanted[1]
                .then(|| Tensor::new(args.input_shape(1).clone(), vec![g.speed]))
                .transpose()?,
        ];
        Ok(out.into())
    }
}

/// Registers `panel.steady` and `panel.unsteady`.
pub fn register(r: &mut Registry) -> Result<(), OpError> {
    let mut steady_attrs = common_attrs();
    steady_attrs.push(AttrSpec::optional(
        "wake_length",
        AttrKind::Float,
        Attr::Float(50.0),
    ));
    r.register(
        OpInfo::new(
            Steady::NAME,
            "steady source-doublet panel solve (Dirichlet, Kutta, flat wake): forces and moments",
            Arity::Fixed(vec!["nodes", "speed"]),
            steady_attrs,
            |a| {
                let (mut cfg, vtk) = base_config(Steady::NAME, a)?;
                let len = a.float(Steady::NAME, "wake_length")?;
                if !(len > 0.0 && len.is_finite()) {
                    return Err(OpError::invalid(
                        Steady::NAME,
                        format!("wake_length must be positive, got {len}"),
                    ));
                }
                cfg.steady_wake = Some(len);
                Ok(Arc::new(Steady { cfg, vtk }) as Arc<dyn Operator>)
            },
        )
        .with_outputs(&["force", "moment", "pressure", "friction"]),
    )?;
    let mut attrs = common_attrs();
    attrs.push(AttrSpec::optional("wake_rows", AttrKind::Int, Attr::Int(0)));
    attrs.push(AttrSpec::optional(
        "first_wake",
        AttrKind::Float,
        Attr::Float(0.25),
    ));
    attrs.push(AttrSpec::optional(
        "average_steps",
        AttrKind::Int,
        Attr::Int(0),
    ));
    attrs.push(AttrSpec::optional("dmu_order", AttrKind::Int, Attr::Int(2)));
    r.register(
        OpInfo::new(
            Unsteady::NAME,
            "unsteady source-doublet panel method over a mesh sequence: forces, moments and their period means",
            Arity::Fixed(vec![
                "nodes",
                "velocities",
                "speed",
                "dt",
                "inviscid_scale",
                "friction_scale",
            ]),
            attrs,
            |a| {
                let (mut cfg, vtk) = base_config(Unsteady::NAME, a)?;
                let wr = a.int(Unsteady::NAME, "wake_rows")?;
                let av = a.int(Unsteady::NAME, "average_steps")?;
                let fw = a.float(Unsteady::NAME, "first_wake")?;
                if wr < 0 || av < 0 {
                    return Err(OpError::invalid(
                        Unsteady::NAME,
                        format!("wake_rows and average_steps must be >= 0, got {wr} and {av}"),
                    ));
                }
                if !(fw > 0.0 && fw.is_finite()) {
                    return Err(OpError::invalid(
                        Unsteady::NAME,
                        format!("first_wake must be positive, got {fw}"),
                    ));
                }
                cfg.wake_rows = wr as usize;
                cfg.average_steps = av as usize;
                cfg.first_wake = fw;
                let order = a.int(Unsteady::NAME, "dmu_order")?;
                if order != 1 && order != 2 {
                    return Err(OpError::invalid(
                        Unsteady::NAME,
                        format!("dmu_order must be 1 or 2, got {order}"),
                    ));
                }
                cfg.dmu_order = order as u8;
                Ok(Arc::new(Unsteady { cfg, vtk }) as Arc<dyn Operator>)
            },
        )
        .with_outputs(&[
            "force",
            "moment",
            "mean_force",
            "mean_moment",
            "mean_pressure",
            "mean_friction",
        ]),
    )?;
    declare_units(r)
}

/// The panel operators' units: nodes in m, node velocities and the free stream in m/s,
/// the time step in s, the scale factors dimensionless; forces in N and moments in N m
/// (J). A plain number is read as SI.
fn declare_units(r: &mut Registry) -> Result<(), OpError> {
    use eel_runtime::{Dim, InUnit as I, OutUnit as O, UnitSig, Units};
    let (m, n, nm) = (Dim::METRE, Dim::NEWTON, Dim::JOULE);
    let one = Dim::NONE;
    r.declare_units(
        Steady::NAME,
        Units::Sig(UnitSig::new(
            &[I::Is(m), I::Is(Dim::SPEED)],
            &[O::Is(n), O::Is(nm), O::Is(n), O::Is(n)],
        )),
    )?;
    r.declare_units(
        Unsteady::NAME,
        Units::Sig(UnitSig::new(
            &[
                I::Is(m),
                I::Is(Dim::SPEED),
                I::Is(Dim::SPEED),
                I::Is(Dim::SECOND),
                I::Is(one),
                I::Is(one),
            ],
            &[O::Is(n), O::Is(nm), O::Is(n), O::Is(nm), O::Is(n), O::Is(n)],
        )),
    )
}
