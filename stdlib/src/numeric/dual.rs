//! A one-direction forward-mode dual number, `x = v + d ε` with `ε² = 0`: generic
//! [`Real`] code run on [`Dual`] gives exact directional derivatives, one input direction
//! per pass.
//!
//! The beam operators differentiate their small per-element and per-section formulas
//! this way and accumulate the results in reverse themselves: the formulas are written
//! once, and their derivatives are exact to round-off (no finite differences).

use super::Real;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// `v + d ε`: a value and its derivative along one direction.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Dual {
    /// Value.
    pub v: f64,
    /// Derivative.
    pub d: f64,
}

impl Dual {
    /// A value with derivative `d`.
    pub fn new(v: f64, d: f64) -> Self {
        Dual { v, d }
    }
}

impl Add for Dual {
    type Output = Dual;
    fn add(self, o: Dual) -> Dual {
        Dual::new(self.v + o.v, self.d + o.d)
    }
}

impl Sub for Dual {
    type Output = Dual;
    fn sub(self, o: Dual) -> Dual {
        Dual::new(self.v - o.v, self.d - o.d)
    }
}

impl Mul for Dual {
    type Output = Dual;
    fn mul(self, o: Dual) -> Dual {
        Dual::new(self.v * o.v, self.d * o.v + self.v * o.d)
    }
}

impl Div for Dual {
    type Output = Dual;
    fn div(self, o: Dual) -> Dual {
        let q = self.v / o.v;
        Dual::new(q, (self.d - q * o.d) / o.v)
    }
}

impl Neg for Dual {
    type Output = Dual;
    fn neg(self) -> Dual {
        Dual::new(-self.v, -self.d)
    }
}

impl Add<f64> for Dual {
    type Output = Dual;
    fn add(self, o: f64) -> Dual {
        Dual::new(self.v + o, self.d)
    }
}

impl Sub<f64> for Dual {
    type Output = Dual;
    fn sub(self, o: f64) -> Dual {
        Dual::new(self.v - o, self.d)
    }
}

impl Mul<f64> for Dual {
    type Output = Dual;
    fn mul(self, o: f64) -> Dual {
        Dual::new(self.v * o, self.d * o)
    }
}

impl Div<f64> for Dual {
    type Output = Dual;
    fn div(self, o: f64) -> Dual {
        Dual::new(self.v / o, self.d / o)
    }
}

impl Real for Dual {
    fn cst(v: f64) -> Self {
        Dual::new(v, 0.0)
    }
    fn val(self) -> f64 {
        self.v
    }
    fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        Dual::new(s, 0.5 * self.d / s)
    }
    fn ln(self) -> Self {
        Dual::new(self.v.ln(), self.d / self.v)
    }
    fn powi(self, n: i32) -> Self {
        Dual::new(self.v.powi(n), self.d * f64::from(n) * self.v.powi(n - 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_of_a_rational_expression_are_exact() {
        // f(x) = sqrt(x) * x / (1 + x) - x: f'(x) = (3 sqrt(x)/2 + sqrt(x)^3/2)/(1+x)^2 - 1.
        let f = |x: Dual| x.sqrt() * x / (Dual::cst(1.0) + x) - x;
        let x = 2.5;
        let y = f(Dual::new(x, 1.0));
        let s = x.sqrt();
        let want = (1.5 * s + 0.5 * s * s * s) / ((1.0 + x) * (1.0 + x)) - 1.0;
        assert!((y.d - want).abs() < 1e-15, "{} vs {want}", y.d);
        assert!((y.v - (s * x / (1.0 + x) - x)).abs() < 1e-15);
    }

    #[test]
    fn mixed_scalar_operations_logarithm_and_powers_are_exact() {
        // g(x) = ln(x) * 3 + x^3 / 2 - 1: g'(x) = 3 / x + 1.5 x^2.
        let g = |x: Dual| x.ln() * 3.0 + x.powi(3) / 2.0 - 1.0 + (x - 0.5) * 0.0;
        let x = 1.7;
        let y = g(Dual::new(x, 1.0));
        assert!((y.d - (3.0 / x + 1.5 * x * x)).abs() < 1e-14);
        assert!((y.v - (3.0 * x.ln() + 0.5 * x.powi(3) - 1.0)).abs() < 1e-15);
    }
}
