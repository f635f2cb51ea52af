//! # beam: 3D Euler–Bernoulli frames with exact derivatives
//!
//! The structural model of the robot's dynamic method (`docs/stdlib-beam.md` has every
//! equation and the input/output layouts):
//!
//! - [`element`]: the 12-DOF frame element, consistent mass, assembly, and the exact
//!   derivatives of the assembled matrices (dual numbers per element, see [`crate::numeric::Dual`]);
//! - [`statics`]: `beam.static`, a linear static solve `K u = f`;
//! - [`modal`]: `beam.modes`, natural frequencies `K φ = ω² M φ`;
//! - [`dynamics`]: generalized-alpha time stepping (Rust API) and `beam.periodic`, the
//!   periodic steady state of the generalized-alpha recurrence, solved exactly by a
//!   discrete Fourier transform over the period, with its own exact adjoint;
//! - [`transient`]: `beam.transient`, the generalized-alpha response from rest, with the
//!   transposed recurrence as its adjoint;
//! - [`section`]: `beam.section`, composite cross-section properties from a wire-frame;
//! - [`actuation`]: `beam.actuator_loads` (equal and opposite module end moments) and
//!   `beam.power` (instantaneous and mean input power);
//! - [`body`]: `beam.body_displacements`, body points moving with the beam states;
//! - [`export`]: histories as CSV/JSON and the deformed center-line as SVG (Rust API).
//!
//! Node DOFs are `[u_x, u_y, u_z, θ_x, θ_y, θ_z]` in global axes; section properties per
//! element are `[EA, EI_y, EI_z, GJ, rho_A, rho_J]` in the element's local axes.

pub mod actuation;
pub mod body;
pub mod dynamics;
pub mod element;
pub mod export;
pub mod modal;
pub mod section;
pub mod statics;
pub mod transient;

/// Errors of the beam family: the standard library's shared
/// [`crate::error::PhysicsError`]. A frame, section or setting that does not define a
/// beam (zero-area sections, non-positive properties, `rho_inf` outside [0, 1]) is
/// invalid input; a matrix that is not positive definite or singular for valid input is a
/// numerical failure.
pub type BeamError = crate::error::PhysicsError;

/// Results of the beam routines.
pub type BeamResult<T> = Result<T, BeamError>;

use eel_runtime::{Attr, AttrKind, AttrSpec, Attrs, OpError, Registry, Shape, Tensor};
use element::{Frame, N_PROPS, NODE_DOF};

/// Adds the `beam.*` operators to `r`.
pub fn register(r: &mut Registry) -> Result<(), OpError> {
    statics::register(r)?;
    modal::register(r)?;
    dynamics::register(r)?;
    section::register(r)?;
    actuation::register(r)?;
    body::register(r)?;
    transient::register(r)?;
    declare_units(r)
}

/// The beam operators' units. Section properties, material lists, loads and generalized
/// displacements mix quantities (N and N m, m and rad) and are not checked; a
/// displacement history is labelled by its translations (m, m/s, m/s^2: rotations are
/// dimensionless), node coordinates are metres, a frequency Hz, a time step s, power W.
/// A plain number is read as SI.
fn declare_units(r: &mut Registry) -> Result<(), OpError> {
    use eel_runtime::{Dim, InUnit as I, OutUnit as O, UnitSig, Units};
    let m = Dim::METRE;
    let accel = Dim::SPEED.mul(Dim::HERTZ);
    let sig = |i: &[I], o: &[O]| Units::Sig(UnitSig::new(i, o));
    let history = [O::Is(m), O::Is(Dim::SPEED), O::Is(accel)];
    for (name, units) in [
        (
            "beam.section",
            sig(&[I::Is(m), I::Any], &[O::Is(Dim::NONE), O::Is(Dim::NONE)]),
        ),
        ("beam.static", sig(&[I::Is(m), I::Any, I::Any], &[O::Is(m)])),
        ("beam.modes", sig(&[I::Is(m), I::Any], &[O::Is(Dim::HERTZ)])),
        (
            "beam.periodic",
            sig(
                &[I::Is(m), I::Any, I::Any, I::Is(Dim::HERTZ), I::Any],
                &history,
            ),
        ),
        (
            "beam.transient",
            sig(
                &[I::Is(m), I::Any, I::Any, I::Is(Dim::SECOND), I::Any],
                &history,
            ),
        ),
        (
            "beam.actuator_loads",
            sig(&[I::Any, I::Is(Dim::NONE)], &[O::Like(0)]),
        ),
        (
            "beam.power",
            sig(&[I::Any, I::Any], &[O::Is(Dim::WATT), O::Is(Dim::WATT)]),
        ),
        (
            "beam.body_displacements",
            sig(&[I::Is(m), I::Like(0), I::Any], &[O::Like(2)]),
        ),
    ] {
        r.declare_units(name, units)?;
    }
    Ok(())
}

/// The frame attributes shared by `beam.static`, `beam.modes` and `beam.periodic`:
/// connectivity, clamped nodes and the reference direction of the local `e2` axes.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameSpec {
    /// Element connectivity as flat node pairs; empty means a chain `0-1, 1-2, ...`.
    pub elements: Vec<i64>,
    /// Nodes whose six DOFs are clamped.
    pub fixed: Vec<i64>,
    /// Reference direction for the local `e2` axes.
    pub up: [f64; 3],
}

impl FrameSpec {
    /// The attribute declarations (`elements`, `fixed`, `up`).
    pub fn attr_specs() -> Vec<AttrSpec> {
        vec![
            AttrSpec::optional("elements", AttrKind::Ints, Attr::Ints(vec![])),
            AttrSpec::optional("fixed", AttrKind::Ints, Attr::Ints(vec![])),
            AttrSpec::optional("up", AttrKind::Floats, Attr::Floats(vec![0.0, 1.0, 0.0])),
        ]
    }

    /// Reads the attributes.
    pub fn from_attrs(op: &str, a: &Attrs) -> Result<Self, OpError> {
        let up = a.floats(op, "up")?;
        let up: [f64; 3] = up.as_slice().try_into().map_err(|_| {
            OpError::invalid(op, format!("`up` must have 3 components, got {}", up.len()))
        })?;
        let n2 = up.iter().map(|v| v * v).sum::<f64>();
        if n2.is_nan() || n2 <= 0.0 || !n2.is_finite() {
            return Err(OpError::invalid(
                op,
                format!("`up` must be a nonzero finite vector, got {up:?}"),
            ));
        }
        let elements = a.ints(op, "elements")?;
        if elements.len() % 2 != 0 {
            return Err(OpError::invalid(
                op,
                format!(
                    "`elements` must hold node pairs, got {} numbers",
                    elements.len()
                ),
            ));
        }
        Ok(FrameSpec {
            elements,
            fixed: a.ints(op, "fixed")?,
            up,
        })
    }

    /// The connectivity for `n` nodes (checked).
    pub fn connectivity(&self, op: &str, n: usize) -> Result<Vec<[usize; 2]>, OpError> {
        if self.elements.is_empty() {
            return Ok((1..n).map(|i| [i - 1, i]).collect());
        }
        self.elements
            .chunks(2)
            .map(|p| {
                let ok = |v: i64| v >= 0 && (v as usize) < n;
                if ok(p[0]) && ok(p[1]) && p[0] != p[1] {
                    Ok([p[0] as usize, p[1] as usize])
                } else {
                    Err(OpError::invalid(
                        op,
                        format!(
                            "element ({}, {}) must join two distinct nodes of 0..{n}",
                            p[0], p[1]
                        ),
                    ))
                }
            })
            .collect()
    }

    /// Free DOFs (global indices, increasing) for `n` nodes.
    pub fn free_dofs(&self, op: &str, n: usize) -> Result<Vec<usize>, OpError> {
        let mut fixed = vec![false; n];
        for &f in &self.fixed {
            if f < 0 || f as usize >= n {
                return Err(OpError::invalid(
                    op,
                    format!("fixed node {f} is not one of 0..{n}"),
                ));
            }
            fixed[f as usize] = true;
        }
        Ok((0..n * NODE_DOF).filter(|d| !fixed[d / NODE_DOF]).collect())
    }

    /// Checks `nodes [n, 3]` and `props [n_el, 6]` or `[6]`; returns `(n, n_el)`.
    pub fn check_shapes(
        &self,
        op: &str,
        all: &[&Shape],
        nodes: &Shape,
        props: &Shape,
    ) -> Result<(usize, usize), OpError> {
        let n = match nodes.dims() {
            [n, 3] if *n >= 2 => *n,
            _ => {
                return Err(OpError::shape(
                    op,
                    all,
                    "nodes must have shape [n, 3] with n >= 2",
                ));
            }
        };
        let n_el = self.connectivity(op, n)?.len();
        match props.dims() {
            [6] => {}
            [e, 6] if *e == n_el => {}
            _ => {
                return Err(OpError::shape(
                    op,
                    all,
                    format!("props must have shape [6] or [{n_el}, 6] (one row per element)"),
                ));
            }
        }
        self.free_dofs(op, n)?;
        Ok((n, n_el))
    }

    /// The frame from input tensors (values validated).
    pub fn frame(&self, op: &str, nodes: &Tensor, props: &Tensor) -> Result<Frame, OpError> {
        let n = nodes.dims()[0];
        let elements = self.connectivity(op, n)?;
        let f = Frame {
            nodes: nodes.data().chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
            props: props_per_element(props, elements.len()),
            elements,
            up: self.up,
        };
        f.validate().map_err(|e| e.at(op))?;
        Ok(f)
    }
}

/// Rows of a `[6]` (uniform) or `[n_el, 6]` property tensor, one per element.
pub fn props_per_element(props: &Tensor, n_el: usize) -> Vec<[f64; N_PROPS]> {
    let d = props.data();
    (0..n_el)
        .map(|e| {
            let r = if props.shape().rank() == 1 { 0 } else { e };
            std::array::from_fn(|i| d[r * N_PROPS + i])
        })
        .collect()
}

/// The cotangent of a property tensor of shape `shape` from per-element sums.
pub fn props_cotangent(gp: &[[f64; N_PROPS]], shape: &Shape) -> Result<Tensor, OpError> {
    let data = if shape.rank() == 1 {
        (0..N_PROPS)
            .map(|i| gp.iter().map(|r| r[i]).sum())
            .collect()
    } else {
        gp.iter().flatten().copied().collect()
    };
    Tensor::new(shape.clone(), data)
}

/// Per-node tangents `[3]` from an optional `[n, 3]` tangent.
pub fn node_tangent(t: Option<&Tensor>, n: usize) -> Vec<[f64; 3]> {
    match t {
        Some(t) => t.data().chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
        None => vec![[0.0; 3]; n],
    }
}

/// Per-element property tangents from an optional `[6]` or `[n_el, 6]` tangent.
pub fn props_tangent(t: Option<&Tensor>, n_el: usize) -> Vec<[f64; N_PROPS]> {
    match t {
        Some(t) => props_per_element(t, n_el),
        None => vec![[0.0; N_PROPS]; n_el],
    }
}

/// A full-size dense matrix with `sub` (over `free` DOFs) scattered into it.
pub fn expand(sub: &faer::Mat<f64>, free: &[usize], n: usize) -> faer::Mat<f64> {
    let mut m = faer::Mat::zeros(n, n);
    for (i, &fi) in free.iter().enumerate() {
        for (j, &fj) in free.iter().enumerate() {
            m[(fi, fj)] = sub[(i, j)];
        }
    }
    m
}

/// The `free × free` block of a full matrix.
pub fn restrict(full: &faer::Mat<f64>, free: &[usize]) -> faer::Mat<f64> {
    faer::Mat::from_fn(free.len(), free.len(), |i, j| full[(free[i], free[j])])
}

/// Fails with a clear message if a tensor holds NaN or infinity.
pub fn check_finite(op: &str, what: &str, t: &Tensor) -> Result<(), OpError> {
    if t.is_finite() {
        Ok(())
    } else {
        Err(OpError::invalid(
            op,
            format!("{what} must be finite (got NaN or infinity)"),
        ))
    }
}
