//! # eel-stdlib
//!
//! Physics operators registered into an [`eel_runtime::Registry`]; [`register`] is the
//! entry point the compiler and user programs call. Each family is a module registering
//! its operators under its name:
//! - [`geometry`]: B-spline volumes, projection, fitting, FFD with the sectional
//!   parameterization, mesh extraction for the eel body, `geometry.*`;
//! - [`beam`]: 3D Euler–Bernoulli frames (static, modal, periodic generalized-alpha
//!   dynamics, composite sections, actuator loads and input power), `beam.*`;
//! - [`panel`]: unsteady source–doublet panel method with Kutta condition, prescribed
//!   wake, unsteady Bernoulli pressure and Thwaites skin friction, `panel.*`;
//! - [`fem`]: static nonlinear Neo-Hookean solid with follower pressure, `fem.*`;
//! - [`numeric`]: the shared toolkit (one scalar trait with dual and tape types, 3-vector
//!   helpers, dense factorizations with explicit parallelism) and [`error`], the
//!   families' shared error type;
//! - [`io`]: reading the data files path attributes name (regular files, a size limit).

use eel_runtime::Registry;

pub mod beam;
pub mod error;
pub mod fem;
pub mod geometry;
pub mod io;
pub mod numeric;
pub mod panel;

/// A registry with the runtime primitives and every stdlib operator.
pub fn registry() -> Registry {
    let mut r = Registry::with_primitives();
    register(&mut r);
    r
}

/// Adds the stdlib operators to `r`.
pub fn register(r: &mut Registry) {
    geometry::register(r);
    beam::register(r).expect("beam operator names are unique");
    panel::register(r).expect("panel operator names are unique");
    fem::register(r);
}
