//! The scalar abstraction of the standard library's generic formulas ([`Real`]) and the
//! 3-vector helpers written on it.
//!
//! A formula written once on `T: Real` runs on `f64` for values, on [`super::Dual`] for
//! exact directional derivatives and on [`super::Var`] for exact reverse-mode gradients,
//! so a derivative is always the derivative of the code that produced the value.

use std::ops::{Add, Div, Mul, Neg, Sub};

/// The scalar arithmetic the generic physics formulas need: implemented by `f64`
/// (values), [`super::Dual`] (one forward direction) and [`super::Var`] (reverse, on a tape).
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
{
    /// A constant.
    fn cst(x: f64) -> Self;
    /// The value.
    fn val(self) -> f64;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Integer power.
    fn powi(self, n: i32) -> Self;
}

impl Real for f64 {
    fn cst(x: f64) -> Self {
        x
    }
    fn val(self) -> f64 {
        self
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn ln(self) -> Self {
        f64::ln(self)
    }
    fn powi(self, n: i32) -> Self {
        f64::powi(self, n)
    }
}

/// A 3-vector of scalars.
pub type V3<T> = [T; 3];

/// `a + b`.
pub fn add<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
/// `a - b`.
pub fn sub<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
/// `s a`.
pub fn scale<T: Real>(a: V3<T>, s: T) -> V3<T> {
    [a[0] * s, a[1] * s, a[2] * s]
}
/// `a . b`.
pub fn dot<T: Real>(a: V3<T>, b: V3<T>) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
/// `a x b`.
pub fn cross<T: Real>(a: V3<T>, b: V3<T>) -> V3<T> {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
/// `|a|`.
pub fn norm<T: Real>(a: V3<T>) -> T {
    dot(a, a).sqrt()
}
/// The values of a vector.
pub fn vals<T: Real>(a: V3<T>) -> [f64; 3] {
    [a[0].val(), a[1].val(), a[2].val()]
}
