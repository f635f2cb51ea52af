//! # eel-stdlib
//!
//! Physics operators (geometry, beam, panel method, FEM) registered into an
//! [`eel_runtime::Registry`]. No physics operator has landed yet; [`register`] is the
//! entry point the compiler and user programs call, and today it registers the
//! runtime's primitives only.

pub mod geometry;

use eel_runtime::Registry;

/// A registry with the runtime primitives and every stdlib operator.
pub fn registry() -> Registry {
    let mut r = Registry::with_primitives();
    register(&mut r);
    r
}

/// Adds the stdlib operators to `r` (none yet; see the module docs).
pub fn register(r: &mut Registry) {
    geometry::register(r);
}
