//! # eel-stdlib
//!
//! Physics operators registered into an [`eel_runtime::Registry`]. Today: the unsteady
//! source–doublet panel method [`panel`] (`panel.steady`, `panel.unsteady`). [`register`]
//! is the entry point the compiler and user programs call.

pub mod panel;

use eel_runtime::Registry;

/// A registry with the runtime primitives and every stdlib operator.
pub fn registry() -> Registry {
    let mut r = Registry::with_primitives();
    register(&mut r);
    r
}

/// Adds the stdlib operators to `r`.
///
/// # Panics
/// If one of their names is already registered (a programming error: the stdlib names
/// are fixed and distinct from the primitives).
pub fn register(r: &mut Registry) {
    panel::register(r).expect("stdlib operator names are unique");
}
