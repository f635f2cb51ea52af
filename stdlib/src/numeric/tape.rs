//! A small tape-based reverse-mode scalar, [`Var`]: generic [`Real`] code run on `Var`
//! records every operation on a thread-local tape, and one reverse sweep gives the exact
//! gradient of the code that produced the values (the panel method's O(N) parts use it in
//! their adjoint).
//!
//! Record with [`Tape::start`], then move the recording out with [`Tape::take`] and read
//! gradients with [`Recording::gradient`].

use super::Real;
use std::cell::RefCell;
use std::ops::{Add, Div, Mul, Neg, Sub};

const NONE: u32 = u32::MAX;

/// One tape entry: up to two parents with their local partial derivatives.
#[derive(Clone, Copy)]
struct Node {
    p: [(u32, f64); 2],
}

/// The thread-local tape of [`Var`] operations.
pub struct Tape;

thread_local! {
    static TAPE: RefCell<Vec<Node>> = const { RefCell::new(Vec::new()) };
}

impl Tape {
    /// Clears the tape of this thread (starts a new recording).
    pub fn start() {
        TAPE.with(|t| t.borrow_mut().clear());
    }

    /// Number of entries recorded so far.
    pub fn len() -> usize {
        TAPE.with(|t| t.borrow().len())
    }

    /// Ends the recording and moves it out of the thread-local storage, so that work run
    /// on this thread afterwards (a rayon task stolen while this thread waits, which may
    /// record a tape of its own) cannot disturb it.
    pub fn take() -> Recording {
        Recording(TAPE.with(|t| std::mem::take(&mut *t.borrow_mut())))
    }

    /// Adjoints of every entry of the current recording for the given seeds.
    pub fn gradient(seeds: &[(Var, f64)]) -> Vec<f64> {
        TAPE.with(|t| sweep(&t.borrow(), seeds))
    }

    fn push(p: [(u32, f64); 2]) -> u32 {
        TAPE.with(|t| {
            let mut t = t.borrow_mut();
            t.push(Node { p });
            (t.len() - 1) as u32
        })
    }
}

/// A finished recording (see [`Tape::take`]).
pub struct Recording(Vec<Node>);

impl Recording {
    /// Adjoints of every entry for the given seeds `(var, cotangent)`.
    pub fn gradient(&self, seeds: &[(Var, f64)]) -> Vec<f64> {
        sweep(&self.0, seeds)
    }
}

/// The reverse sweep over a tape.
fn sweep(t: &[Node], seeds: &[(Var, f64)]) -> Vec<f64> {
    let mut adj = vec![0.0; t.len()];
    for &(v, s) in seeds {
        if v.i != NONE {
            adj[v.i as usize] += s;
        }
    }
    for i in (0..t.len()).rev() {
        let a = adj[i];
        if a == 0.0 {
            continue;
        }
        for &(p, d) in &t[i].p {
            if p != NONE {
                adj[p as usize] += a * d;
            }
        }
    }
    adj
}

/// A scalar recorded on the thread-local tape.
#[derive(Clone, Copy, Debug)]
pub struct Var {
    v: f64,
    i: u32,
}

impl Var {
    /// A new independent variable (a leaf of the tape).
    pub fn leaf(v: f64) -> Var {
        Var {
            v,
            i: Tape::push([(NONE, 0.0); 2]),
        }
    }

    /// The adjoint of this variable in a gradient returned by [`Recording::gradient`].
    pub fn adj(&self, g: &[f64]) -> f64 {
        if self.i == NONE {
            0.0
        } else {
            g[self.i as usize]
        }
    }

    fn unary(v: f64, a: Var, da: f64) -> Var {
        if a.i == NONE {
            return Var { v, i: NONE };
        }
        Var {
            v,
            i: Tape::push([(a.i, da), (NONE, 0.0)]),
        }
    }

    fn binary(v: f64, a: Var, da: f64, b: Var, db: f64) -> Var {
        match (a.i == NONE, b.i == NONE) {
            (true, true) => Var { v, i: NONE },
            (false, true) => Var::unary(v, a, da),
            (true, false) => Var::unary(v, b, db),
            (false, false) => Var {
                v,
                i: Tape::push([(a.i, da), (b.i, db)]),
            },
        }
    }
}

impl Add for Var {
    type Output = Var;
    fn add(self, b: Var) -> Var {
        Var::binary(self.v + b.v, self, 1.0, b, 1.0)
    }
}
impl Sub for Var {
    type Output = Var;
    fn sub(self, b: Var) -> Var {
        Var::binary(self.v - b.v, self, 1.0, b, -1.0)
    }
}
impl Mul for Var {
    type Output = Var;
    fn mul(self, b: Var) -> Var {
        Var::binary(self.v * b.v, self, b.v, b, self.v)
    }
}
impl Div for Var {
    type Output = Var;
    fn div(self, b: Var) -> Var {
        let q = self.v / b.v;
        Var::binary(q, self, 1.0 / b.v, b, -q / b.v)
    }
}
impl Neg for Var {
    type Output = Var;
    fn neg(self) -> Var {
        Var::unary(-self.v, self, -1.0)
    }
}
impl Add<f64> for Var {
    type Output = Var;
    fn add(self, b: f64) -> Var {
        Var::unary(self.v + b, self, 1.0)
    }
}
impl Sub<f64> for Var {
    type Output = Var;
    fn sub(self, b: f64) -> Var {
        Var::unary(self.v - b, self, 1.0)
    }
}
impl Mul<f64> for Var {
    type Output = Var;
    fn mul(self, b: f64) -> Var {
        Var::unary(self.v * b, self, b)
    }
}
impl Div<f64> for Var {
    type Output = Var;
    fn div(self, b: f64) -> Var {
        Var::unary(self.v / b, self, 1.0 / b)
    }
}

impl Real for Var {
    fn cst(x: f64) -> Self {
        Var { v: x, i: NONE }
    }
    fn val(self) -> f64 {
        self.v
    }
    fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        Var::unary(s, self, 0.5 / s)
    }
    fn ln(self) -> Self {
        Var::unary(self.v.ln(), self, 1.0 / self.v)
    }
    fn powi(self, n: i32) -> Self {
        Var::unary(self.v.powi(n), self, f64::from(n) * self.v.powi(n - 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tape_gradient_matches_hand_derivative() {
        Tape::start();
        let x = Var::leaf(1.3);
        let y = Var::leaf(-0.7);
        let f = (x * y + x.sqrt()).ln() * 2.0 + (y / x).powi(3) - y;
        let g = Tape::gradient(&[(f, 1.0)]);
        let (xv, yv) = (1.3f64, -0.7f64);
        let inner = xv * yv + xv.sqrt();
        let dfx = 2.0 * (yv + 0.5 / xv.sqrt()) / inner + 3.0 * (yv / xv).powi(2) * (-yv / xv / xv);
        let dfy = 2.0 * xv / inner + 3.0 * (yv / xv).powi(2) / xv - 1.0;
        assert!((x.adj(&g) - dfx).abs() < 1e-12);
        assert!((y.adj(&g) - dfy).abs() < 1e-12);
    }
}
