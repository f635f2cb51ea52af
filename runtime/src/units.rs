//! Physical dimensions and the unit rules operators declare.
//!
//! [`Dim`] is the exponent vector of the seven SI base dimensions that the language's
//! checker computes for every value (the runtime itself only ever sees SI numbers). An
//! operator's registration ([`crate::OpInfo::with_units`]) says how its inputs' and
//! outputs' dimensions relate: one of the primitive [`UnitRule`]s, a [`UnitSig`]nature
//! per input and output, or a function of the inputs' dimensions and the attributes. The
//! compiler checks every call against it before anything runs, and a mismatch is a
//! compile error naming the operator's input ([`UnitFault`]).

use crate::attrs::Attrs;
use std::fmt;
use std::sync::Arc;

/// Exponents of the seven SI base dimensions, stored doubled so that square roots stay
/// exact (e.g. m^(1/2) is stored as 1).
///
/// Order: length m, mass kg, time s, current A, temperature K, amount mol, luminous
/// intensity cd (see [`Dim::LENGTH`] and friends for the indices).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Dim {
    twice: [i16; 7],
}

/// Base-unit symbols in storage order.
const BASE_SYMBOLS: [&str; 7] = ["m", "kg", "s", "A", "K", "mol", "cd"];
/// Order in which base dimensions are printed (mass first, as in `kg*m/s^2`).
const DISPLAY_ORDER: [usize; 7] = [1, 0, 2, 3, 4, 5, 6];

/// Builds a dimension from whole exponents (m, kg, s, A, K, mol, cd).
const fn dim(m: i16, kg: i16, s: i16, a: i16, k: i16, mol: i16, cd: i16) -> Dim {
    Dim::from_exponents([m, kg, s, a, k, mol, cd])
}

/// Why a rational power of a dimension could not be formed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PowError {
    /// The reduced denominator is not 1 or 2 (or is zero).
    BadDenominator,
    /// Some exponent would not be a multiple of 1/2.
    NotHalfInteger,
    /// Some doubled exponent would not fit in an `i16`.
    Overflow,
}

fn gcd(mut a: i64, mut b: i64) -> i64 {
    a = a.abs();
    b = b.abs();
    while b != 0 {
        let t = a % b;
        a = b;
        b = t;
    }
    a
}

/// Reduces `num/den` to lowest terms with a positive denominator; `None` if `den == 0`.
pub fn reduce(num: i32, den: i32) -> Option<(i64, i64)> {
    if den == 0 {
        return None;
    }
    let (mut n, mut d) = (i64::from(num), i64::from(den));
    let g = gcd(n, d).max(1);
    n /= g;
    d /= g;
    if d < 0 {
        n = -n;
        d = -d;
    }
    Some((n, d))
}

impl Dim {
    /// The dimensionless dimension (all exponents zero).
    pub const NONE: Dim = Dim { twice: [0; 7] };
    /// Length, m.
    pub const METRE: Dim = dim(1, 0, 0, 0, 0, 0, 0);
    /// Mass, kg.
    pub const KILOGRAM: Dim = dim(0, 1, 0, 0, 0, 0, 0);
    /// Time, s.
    pub const SECOND: Dim = dim(0, 0, 1, 0, 0, 0, 0);
    /// Frequency, Hz = 1/s.
    pub const HERTZ: Dim = dim(0, 0, -1, 0, 0, 0, 0);
    /// Speed, m/s.
    pub const SPEED: Dim = dim(1, 0, -1, 0, 0, 0, 0);
    /// Force, N.
    pub const NEWTON: Dim = dim(1, 1, -2, 0, 0, 0, 0);
    /// Pressure and stress, Pa.
    pub const PASCAL: Dim = dim(-1, 1, -2, 0, 0, 0, 0);
    /// Energy and work, J (also a moment, N m).
    pub const JOULE: Dim = dim(2, 1, -2, 0, 0, 0, 0);
    /// Power, W.
    pub const WATT: Dim = dim(2, 1, -3, 0, 0, 0, 0);
    /// Density, kg/m^3.
    pub const DENSITY: Dim = dim(-3, 1, 0, 0, 0, 0, 0);
    /// Area, m^2.
    pub const AREA: Dim = dim(2, 0, 0, 0, 0, 0, 0);

    /// A dimension from whole exponents in the order m, kg, s, A, K, mol, cd.
    pub const fn from_exponents(e: [i16; 7]) -> Dim {
        Dim {
            twice: [
                2 * e[0],
                2 * e[1],
                2 * e[2],
                2 * e[3],
                2 * e[4],
                2 * e[5],
                2 * e[6],
            ],
        }
    }
    /// Index of length (metre) for [`Dim::base`].
    pub const LENGTH: usize = 0;
    /// Index of mass (kilogram) for [`Dim::base`].
    pub const MASS: usize = 1;
    /// Index of time (second) for [`Dim::base`].
    pub const TIME: usize = 2;
    /// Index of electric current (ampere) for [`Dim::base`].
    pub const CURRENT: usize = 3;
    /// Index of thermodynamic temperature (kelvin) for [`Dim::base`].
    pub const TEMPERATURE: usize = 4;
    /// Index of amount of substance (mole) for [`Dim::base`].
    pub const AMOUNT: usize = 5;
    /// Index of luminous intensity (candela) for [`Dim::base`].
    pub const LUMINOUS_INTENSITY: usize = 6;

    /// The base dimension with index `i` (0 = length … 6 = luminous intensity) to the
    /// first power. An index of 7 or more yields [`Dim::NONE`].
    pub fn base(i: usize) -> Dim {
        let mut d = Dim::NONE;
        if let Some(e) = d.twice.get_mut(i) {
            *e = 2;
        }
        d
    }

    /// The doubled exponents, in the order length, mass, time, current, temperature,
    /// amount, luminous intensity (m^(1/2) is 1, m^2 is 4).
    pub fn twice_exponents(&self) -> [i16; 7] {
        self.twice
    }

    /// True if every exponent is zero.
    pub fn is_dimensionless(&self) -> bool {
        self.twice == [0; 7]
    }

    /// The dimension of a product. Exponents saturate at the `i16` range.
    #[allow(clippy::should_implement_trait)] // the name is the checker's API; `*` also works
    pub fn mul(self, o: Dim) -> Dim {
        let mut r = self;
        for (a, b) in r.twice.iter_mut().zip(o.twice) {
            *a = a.saturating_add(b);
        }
        r
    }

    /// The dimension of a quotient. Exponents saturate at the `i16` range.
    #[allow(clippy::should_implement_trait)] // the name is the checker's API; `/` also works
    pub fn div(self, o: Dim) -> Dim {
        let mut r = self;
        for (a, b) in r.twice.iter_mut().zip(o.twice) {
            *a = a.saturating_sub(b);
        }
        r
    }

    /// The dimension raised to an integer power. Exponents saturate at the `i16` range.
    pub fn powi(self, n: i32) -> Dim {
        let mut r = self;
        for a in r.twice.iter_mut() {
            let v = i64::from(*a) * i64::from(n);
            *a = v.clamp(i64::from(i16::MIN), i64::from(i16::MAX)) as i16;
        }
        r
    }

    /// The square root, or `None` if some exponent would become a quarter (for example
    /// the square root of m^(1/2)).
    pub fn sqrt(self) -> Option<Dim> {
        self.pow_rational(1, 2)
    }

    /// The dimension raised to `num/den`. The fraction is reduced first and its
    /// denominator must then be 1 or 2; returns `None` for any other denominator
    /// (including 0), if some exponent would not be a multiple of 1/2, or on overflow.
    pub fn pow_rational(self, num: i32, den: i32) -> Option<Dim> {
        self.checked_pow(num, den).ok()
    }

    /// [`Dim::pow_rational`] with the reason of a failure.
    pub fn checked_pow(self, num: i32, den: i32) -> Result<Dim, PowError> {
        let (n, d) = reduce(num, den).ok_or(PowError::BadDenominator)?;
        if d != 1 && d != 2 {
            return Err(PowError::BadDenominator);
        }
        let mut r = Dim::NONE;
        for (out, &a) in r.twice.iter_mut().zip(self.twice.iter()) {
            let p = i64::from(a) * n;
            if p % d != 0 {
                return Err(PowError::NotHalfInteger);
            }
            *out = i16::try_from(p / d).map_err(|_| PowError::Overflow)?;
        }
        Ok(r)
    }

    /// The product, or `None` on exponent overflow.
    pub fn checked_mul(self, o: Dim) -> Option<Dim> {
        let mut r = self;
        for (a, b) in r.twice.iter_mut().zip(o.twice) {
            *a = a.checked_add(b)?;
        }
        Some(r)
    }

    /// The quotient, or `None` on exponent overflow.
    pub fn checked_div(self, o: Dim) -> Option<Dim> {
        let mut r = self;
        for (a, b) in r.twice.iter_mut().zip(o.twice) {
            *a = a.checked_sub(b)?;
        }
        Some(r)
    }
}

impl std::ops::Mul for Dim {
    type Output = Dim;
    fn mul(self, o: Dim) -> Dim {
        Dim::mul(self, o)
    }
}

impl std::ops::Div for Dim {
    type Output = Dim;
    fn div(self, o: Dim) -> Dim {
        Dim::div(self, o)
    }
}

/// Formats `sym` raised to `twice / 2` (with `twice > 0`).
fn fmt_factor(sym: &str, twice: i32) -> String {
    if twice == 2 {
        sym.to_string()
    } else if twice % 2 == 0 {
        format!("{sym}^{}", twice / 2)
    } else {
        format!("{sym}^({twice}/2)")
    }
}

impl fmt::Display for Dim {
    /// Base SI units, numerator before denominator: `kg*m/s^2`, `kg/(m*s^2)`, `1/s`,
    /// `m^(1/2)`; `1` when dimensionless. The output parses back with `eel_lang::units::Unit::parse`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut num = Vec::new();
        let mut den = Vec::new();
        for &i in &DISPLAY_ORDER {
            let t = i32::from(self.twice[i]);
            if t > 0 {
                num.push(fmt_factor(BASE_SYMBOLS[i], t));
            } else if t < 0 {
                den.push(fmt_factor(BASE_SYMBOLS[i], -t));
            }
        }
        let numerator = if num.is_empty() {
            "1".to_string()
        } else {
            num.join("*")
        };
        match den.len() {
            0 => f.write_str(&numerator),
            1 => write!(f, "{numerator}/{}", den[0]),
            _ => write!(f, "{numerator}/({})", den.join("*")),
        }
    }
}

/// Named dimensions preferred by [`display_unit`].
pub const NAMED_DIMS: [(Dim, &str); 11] = [
    (dim(1, 1, -2, 0, 0, 0, 0), "N"),
    (dim(-1, 1, -2, 0, 0, 0, 0), "Pa"),
    (dim(2, 1, -2, 0, 0, 0, 0), "J"),
    (dim(2, 1, -3, 0, 0, 0, 0), "W"),
    (dim(0, 0, -1, 0, 0, 0, 0), "Hz"),
    (dim(0, 0, 1, 1, 0, 0, 0), "C"),
    (dim(2, 1, -3, -1, 0, 0, 0), "V"),
    (dim(2, 1, -3, -2, 0, 0, 0), "ohm"),
    (dim(1, 0, -1, 0, 0, 0, 0), "m/s"),
    (dim(1, 0, -2, 0, 0, 0, 0), "m/s^2"),
    (dim(-3, 1, 0, 0, 0, 0, 0), "kg/m^3"),
];

/// The preferred name for a dimension when reporting values: `N`, `Pa`, `J`, `W`, `Hz`
/// (only for exactly s^-1), `C`, `V`, `ohm`, `m/s`, `m/s^2`, `kg/m^3`; otherwise the
/// [`Display`](fmt::Display) of the [`Dim`] in base units. Every result parses with
/// `eel_lang::units::Unit::parse` to a unit of scale 1 and the same dimension.
pub fn display_unit(dim: Dim) -> String {
    NAMED_DIMS
        .iter()
        .find(|(d, _)| *d == dim)
        .map_or_else(|| dim.to_string(), |(_, name)| (*name).to_string())
}

/// The unit rules of the primitive operators (the language's arithmetic follows the
/// same algebra).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum UnitRule {
    /// Inputs dimensionless, output dimensionless (`sin`, `exp`, ...).
    Dimensionless,
    /// All tensor inputs the same dimension; output that dimension (`add`, `stack`).
    Same,
    /// Output has the first input's dimension (`sum`, `reshape`, `gather`).
    Keep,
    /// Inputs the same dimension; output dimensionless (`atan2`).
    SameToNone,
    /// Output is the product of the input dimensions (`mul`, `matmul`).
    Product,
    /// Output is input 1 over input 0 (`solve`: x = A⁻¹ b).
    SolveDiv,
    /// Output is input 0 over input 1 (`div`).
    Quotient,
    /// Half the exponents (`sqrt`).
    Sqrt,
    /// Twice the exponents (`square`).
    Square,
    /// No inputs; dimensionless output (`zeros`, `linspace`).
    Nullary,
    /// Dimensionless inputs only (`prod`: its unit would depend on the element count).
    ProdRule,
}

/// What one input of a [`UnitSig`] must be.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InUnit {
    /// Not checked (an array of mixed quantities, such as a beam's six generalized
    /// displacements, or material constants of several kinds).
    Any,
    /// This dimension, or a plain (dimensionless) number, which is read as SI.
    Is(Dim),
    /// The same dimension as input `k` (whatever that is).
    Like(usize),
}

/// What one output of a [`UnitSig`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutUnit {
    /// This dimension.
    Is(Dim),
    /// Input `k`'s dimension (a linear map of it: `geometry.fit` of displacements or of
    /// velocities).
    Like(usize),
    /// Input `k`'s dimension times this one.
    Times(usize, Dim),
}

/// Per-input and per-output units of an operator (outputs in the order of its record
/// fields, or the one output). Units are opt-in per call: a plain (dimensionless) number
/// passes where a unit is declared and is read as SI, and a call none of whose inputs
/// carries a unit returns plain numbers (so a model written without units compiles and
/// behaves as before); a value with a different unit is a [`UnitFault`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnitSig {
    /// One per input (missing trailing entries are [`InUnit::Any`]).
    pub inputs: Vec<InUnit>,
    /// One per output (missing trailing entries are dimensionless).
    pub outputs: Vec<OutUnit>,
}

impl UnitSig {
    /// A signature from its inputs and outputs.
    pub fn new(inputs: &[InUnit], outputs: &[OutUnit]) -> Self {
        UnitSig {
            inputs: inputs.to_vec(),
            outputs: outputs.to_vec(),
        }
    }
}

/// A function computing the outputs' dimensions from the inputs' and the attributes.
pub type UnitFn = Arc<dyn Fn(&[Dim], &Attrs) -> Result<Vec<Dim>, UnitFault> + Send + Sync>;

/// How an operator's units work (declared at registration).
#[derive(Clone, Default)]
pub enum Units {
    /// Not declared: inputs are not checked, the outputs are dimensionless.
    #[default]
    Undeclared,
    /// A primitive rule.
    Rule(UnitRule),
    /// Per input and output.
    Sig(UnitSig),
    /// Computed (for units that depend on an attribute).
    Custom(UnitFn),
}

impl fmt::Debug for Units {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Units::Undeclared => f.write_str("Undeclared"),
            Units::Rule(r) => write!(f, "Rule({r:?})"),
            Units::Sig(s) => write!(f, "Sig({s:?})"),
            Units::Custom(_) => f.write_str("Custom"),
        }
    }
}

/// A call whose units break the operator's rule: which input, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnitFault {
    /// The offending input (0-based).
    pub input: usize,
    /// What was wrong.
    pub kind: FaultKind,
}

/// The kinds of [`UnitFault`].
#[derive(Clone, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FaultKind {
    /// The input must have this dimension.
    Expected(Dim),
    /// The input must have the same dimension as input `k`.
    Unlike(usize),
    /// The input must be dimensionless.
    Dimensionless,
    /// The square root of this dimension has quarter exponents.
    NoSqrt,
    /// `prod` of a quantity with a unit.
    Prod,
}

impl Units {
    /// The outputs' dimensions for inputs of dimensions `dims` (`n_out` outputs), or
    /// the first input that breaks the rule.
    pub fn resolve(
        &self,
        dims: &[Dim],
        attrs: &Attrs,
        n_out: usize,
    ) -> Result<Vec<Dim>, UnitFault> {
        use UnitRule::*;
        fn fault<T>(input: usize, kind: FaultKind) -> Result<T, UnitFault> {
            Err(UnitFault { input, kind })
        }
        let same = || -> Result<(), UnitFault> {
            match dims.iter().skip(1).position(|d| *d != dims[0]) {
                Some(i) => fault(i + 1, FaultKind::Unlike(0)),
                None => Ok(()),
            }
        };
        let first = dims.first().copied().unwrap_or(Dim::NONE);
        let one = |d: Dim| Ok(vec![d; n_out.max(1)]);
        match self {
            Units::Undeclared => Ok(vec![Dim::NONE; n_out.max(1)]),
            Units::Rule(rule) => match rule {
                Dimensionless | ProdRule => match dims.iter().position(|d| !d.is_dimensionless()) {
                    Some(i) if *rule == ProdRule => fault(i, FaultKind::Prod),
                    Some(i) => fault(i, FaultKind::Dimensionless),
                    None => one(Dim::NONE),
                },
                Same => {
                    same()?;
                    one(first)
                }
                Keep => one(first),
                SameToNone => {
                    same()?;
                    one(Dim::NONE)
                }
                Product => one(dims.iter().fold(Dim::NONE, |a, &b| a.mul(b))),
                SolveDiv => one(match dims {
                    [a, b] => b.div(*a),
                    _ => Dim::NONE,
                }),
                Quotient => one(match dims {
                    [a, b] => a.div(*b),
                    _ => Dim::NONE,
                }),
                Sqrt => match first.sqrt() {
                    Some(d) => one(d),
                    None => fault(0, FaultKind::NoSqrt),
                },
                Square => one(first.powi(2)),
                Nullary => one(Dim::NONE),
            },
            Units::Sig(sig) => {
                for (i, &d) in dims.iter().enumerate() {
                    match sig.inputs.get(i).copied().unwrap_or(InUnit::Any) {
                        InUnit::Any => {}
                        // A plain (dimensionless) number is read as SI.
                        InUnit::Is(want) if d != want && !d.is_dimensionless() => {
                            return fault(i, FaultKind::Expected(want));
                        }
                        InUnit::Like(k) if dims.get(k).is_some_and(|&o| o != d) => {
                            return fault(i, FaultKind::Unlike(k));
                        }
                        _ => {}
                    }
                }
                // Plain in, plain out: a call with inputs none of which carries a unit
                // (a model written without units) returns plain numbers. (An operator
                // without inputs, a mesh or volume read from a file, returns its units.)
                let plain = !dims.is_empty() && dims.iter().all(Dim::is_dimensionless);
                let of = |k: usize| dims.get(k).copied().unwrap_or(Dim::NONE);
                Ok((0..n_out.max(1))
                    .map(|o| match sig.outputs.get(o) {
                        Some(OutUnit::Is(_)) if plain => Dim::NONE,
                        Some(OutUnit::Is(d)) => *d,
                        Some(OutUnit::Like(k)) => of(*k),
                        Some(OutUnit::Times(..)) if plain => Dim::NONE,
                        Some(OutUnit::Times(k, d)) => of(*k).mul(*d),
                        None => Dim::NONE,
                    })
                    .collect())
            }
            Units::Custom(f) => f(dims, attrs),
        }
    }
}
