//! # eel-stdlib
//!
//! Physics operators (geometry, beam, panel method, FEM) registered into an
//! [`eel_runtime::Registry`]. [`register`] is the entry point the compiler and user
//! programs call; each physics family is a module that registers its operators under its
//! name (`geometry.*`, see [`geometry`]).

pub mod geometry;

use eel_runtime::Registry;

/// A registry with the runtime primitives and every stdlib operator.
pub fn registry() -> Registry {
    let mut r = Registry::with_primitives();
    register(&mut r);
    r
}

/// Adds the stdlib operators to `r`.
pub fn register(r: &mut Registry) {
    geometry::register(r);
}
