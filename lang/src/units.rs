//! Physical units and dimensional analysis for the language front end.
//!
//! A quantity in an `.eel` model may carry a unit in brackets, e.g. `[kg/m^3]`. This
//! module parses the text between the brackets into a [`Unit`]: its [`Dim`] (the
//! exponents of the seven SI base dimensions) and the affine map that converts a value
//! in that unit to SI (`value_si = value * scale + offset`). The checker uses [`Dim`]
//! algebra to verify that sums, comparisons and function arguments are dimensionally
//! consistent, and [`display_unit`] to name a dimension when reporting values.
//!
//! # Grammar
//!
//! ```text
//! unit     := product
//! product  := factor ( ('*' | '/' | whitespace) factor )*     left to right
//! factor   := atom ( '^' exponent )?
//! atom     := symbol | '1' | '%' | '(' product ')'
//! exponent := ['+'|'-'] digits | '(' ['+'|'-'] digits [ '/' digits ] ')'
//! ```
//!
//! `/` binds like `*` and the product is read left to right, so `a/b*c` is `(a/b)*c`
//! and `a/b/c` is `a/(b*c)`. Exponents are integers or fractions whose reduced
//! denominator is 1 or 2 (`m^(1/2)`); exponents bind to the atom before them only, so
//! `kg/m^3` is `kg/(m^3)` and `cm^2` is `(cm)^2`.
//!
//! # Symbols
//!
//! Base units `m g s A K mol cd`; derived `Hz N Pa J W C V ohm` (also `Ω`), `rad`,
//! `sr`, `L`, `bar`; all of these take the SI prefixes `Y Z E P T G M k h da d c m u µ
//! n p f a z y` (`kg` is kilo-gram). Units without prefixes: `deg` (π/180, an angle,
//! dimensionless), `min`, `h` (hour), `day`, `atm`, `psi`, `rpm`, `in`, `ft`, `lb`,
//! `lbf`, `%` and the temperatures with an offset, `degC` and `degF`. A symbol that is
//! itself a known unit always wins over a prefix reading (`min`, `mol`, `Pa`, `cd`,
//! `h` are units, not prefix + unit).

use std::fmt;

use eel_runtime::units::reduce;
pub use eel_runtime::units::{Dim, PowError, display_unit};

/// Builds a dimension from whole exponents (m, kg, s, A, K, mol, cd).
const fn dim(m: i16, kg: i16, s: i16, a: i16, k: i16, mol: i16, cd: i16) -> Dim {
    Dim::from_exponents([m, kg, s, a, k, mol, cd])
}

/// A parsed unit: its dimension and the map that converts a value in this unit to SI,
/// `value_si = value * scale + offset`.
///
/// `offset` is nonzero only for `degC` and `degF`, which are only allowed alone (as the
/// whole unit text), never inside compound units.
#[derive(Clone, Debug, PartialEq)]
pub struct Unit {
    /// The physical dimension.
    pub dim: Dim,
    /// Factor from this unit to SI (e.g. 1000 for `kPa`, π/180 for `deg`).
    pub scale: f64,
    /// Additive offset to SI after scaling (273.15 for `degC`, 0 for all but temperatures).
    pub offset: f64,
    /// The unit text as written, with surrounding whitespace removed.
    pub text: String,
}

impl Unit {
    /// Parses the text between the brackets of a unit annotation such as `[kg/m^3]`.
    /// Errors carry a byte range inside `text`; this never panics.
    pub fn parse(text: &str) -> Result<Unit, UnitError> {
        let trimmed = text.trim();
        if trimmed.is_empty() {
            return Err(UnitError::new(0, text.len(), "empty unit")
                .with_hint("write `[1]` for a dimensionless quantity"));
        }
        let mut p = Parser {
            src: text,
            pos: 0,
            depth: 0,
            offset_symbol: None,
        };
        p.skip_ws();
        let q = p.parse_product()?;
        p.skip_ws();
        if let Some(c) = p.peek() {
            // The product loop stops only at the end or at `)`.
            let e = p.pos + c.len_utf8();
            return Err(UnitError::new(p.pos, e, "unmatched `)`"));
        }
        let mut offset = 0.0;
        if let Some((start, end, name, off)) = p.offset_symbol {
            if trimmed != name {
                return Err(UnitError::new(
                    start,
                    end,
                    format!("`{name}` has an offset and can only be used alone, as in `[{name}]`"),
                )
                .with_hint("use `K` for temperature differences and rates, e.g. `K/s`"));
            }
            offset = off;
        }
        Ok(Unit {
            dim: q.dim,
            scale: q.scale,
            offset,
            text: trimmed.to_string(),
        })
    }

    /// The dimensionless unit `1` (scale 1, no offset).
    pub fn dimensionless() -> Unit {
        Unit {
            dim: Dim::NONE,
            scale: 1.0,
            offset: 0.0,
            text: "1".to_string(),
        }
    }

    /// Converts a value in this unit to SI: `value * scale + offset`.
    pub fn to_si(&self, value: f64) -> f64 {
        value * self.scale + self.offset
    }

    /// Converts an SI value to this unit: `(value_si - offset) / scale`.
    pub fn from_si(&self, value_si: f64) -> f64 {
        (value_si - self.offset) / self.scale
    }
}

/// An error in unit text: a byte range inside the unit text, a message and, for
/// unknown symbols and common mistakes, a hint such as "did you mean `kg`?".
#[derive(Clone, Debug, PartialEq)]
pub struct UnitError {
    /// Start of the offending byte range (inclusive) within the unit text.
    pub start: usize,
    /// End of the offending byte range (exclusive) within the unit text.
    pub end: usize,
    /// What went wrong.
    pub message: String,
    /// An optional suggestion, e.g. "did you mean `kg`?".
    pub hint: Option<String>,
}

impl UnitError {
    fn new(start: usize, end: usize, message: impl Into<String>) -> UnitError {
        UnitError {
            start,
            end,
            message: message.into(),
            hint: None,
        }
    }

    fn with_hint(mut self, hint: impl Into<String>) -> UnitError {
        self.hint = Some(hint.into());
        self
    }
}

impl fmt::Display for UnitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)?;
        if let Some(h) = &self.hint {
            write!(f, " ({h})")?;
        }
        Ok(())
    }
}

impl std::error::Error for UnitError {}

// ---------------------------------------------------------------------------------------
// Symbol tables
// ---------------------------------------------------------------------------------------

/// One unit symbol: `scale * 10^exp10` converts to SI (after any prefix).
struct SymbolDef {
    name: &'static str,
    dim: Dim,
    scale: f64,
    exp10: i32,
    offset: f64,
    prefixable: bool,
}

const fn sym(name: &'static str, dim: Dim, scale: f64, exp10: i32, prefixable: bool) -> SymbolDef {
    SymbolDef {
        name,
        dim,
        scale,
        exp10,
        offset: 0.0,
        prefixable,
    }
}

const LEN: Dim = dim(1, 0, 0, 0, 0, 0, 0);
const MASS: Dim = dim(0, 1, 0, 0, 0, 0, 0);
const TIME: Dim = dim(0, 0, 1, 0, 0, 0, 0);
const TEMP: Dim = dim(0, 0, 0, 0, 1, 0, 0);
const FREQ: Dim = dim(0, 0, -1, 0, 0, 0, 0);
const FORCE: Dim = dim(1, 1, -2, 0, 0, 0, 0);
const PRESSURE: Dim = dim(-1, 1, -2, 0, 0, 0, 0);
const RESISTANCE: Dim = dim(2, 1, -3, -2, 0, 0, 0);

/// `rpm` is revolutions per minute taken as a frequency: 1 rpm = 1/60 Hz (not 2π/60
/// rad/s; multiply by `2*pi` explicitly for an angular velocity).
const RPM_SCALE: f64 = 1.0 / 60.0;

/// Every known symbol. Prefixes apply only where `prefixable` is set.
const SYMBOLS: &[SymbolDef] = &[
    sym("m", LEN, 1.0, 0, true),
    sym("g", MASS, 1.0, -3, true),
    sym("s", TIME, 1.0, 0, true),
    sym("A", dim(0, 0, 0, 1, 0, 0, 0), 1.0, 0, true),
    sym("K", TEMP, 1.0, 0, true),
    sym("mol", dim(0, 0, 0, 0, 0, 1, 0), 1.0, 0, true),
    sym("cd", dim(0, 0, 0, 0, 0, 0, 1), 1.0, 0, true),
    sym("Hz", FREQ, 1.0, 0, true),
    sym("N", FORCE, 1.0, 0, true),
    sym("Pa", PRESSURE, 1.0, 0, true),
    sym("J", dim(2, 1, -2, 0, 0, 0, 0), 1.0, 0, true),
    sym("W", dim(2, 1, -3, 0, 0, 0, 0), 1.0, 0, true),
    sym("C", dim(0, 0, 1, 1, 0, 0, 0), 1.0, 0, true),
    sym("V", dim(2, 1, -3, -1, 0, 0, 0), 1.0, 0, true),
    sym("ohm", RESISTANCE, 1.0, 0, true),
    sym("\u{3a9}", RESISTANCE, 1.0, 0, true), // Greek capital omega
    sym("\u{2126}", RESISTANCE, 1.0, 0, true), // ohm sign
    sym("rad", Dim::NONE, 1.0, 0, true),
    sym("sr", Dim::NONE, 1.0, 0, false),
    sym("deg", Dim::NONE, std::f64::consts::PI / 180.0, 0, false),
    sym("min", TIME, 60.0, 0, false),
    sym("h", TIME, 3600.0, 0, false),
    sym("day", TIME, 86400.0, 0, false),
    sym("L", dim(3, 0, 0, 0, 0, 0, 0), 1.0, -3, true),
    sym("bar", PRESSURE, 1.0, 5, true),
    sym("atm", PRESSURE, 101_325.0, 0, false),
    sym("psi", PRESSURE, 6_894.757_293_168_361, 0, false),
    sym("rpm", FREQ, RPM_SCALE, 0, false),
    sym("in", LEN, 0.0254, 0, false),
    sym("ft", LEN, 0.3048, 0, false),
    sym("lb", MASS, 0.453_592_37, 0, false),
    sym("lbf", FORCE, 4.448_221_615_260_5, 0, false),
    SymbolDef {
        name: "degC",
        dim: TEMP,
        scale: 1.0,
        exp10: 0,
        offset: 273.15,
        prefixable: false,
    },
    SymbolDef {
        name: "degF",
        dim: TEMP,
        scale: 5.0 / 9.0,
        exp10: 0,
        offset: 273.15 - 32.0 * 5.0 / 9.0,
        prefixable: false,
    },
];

/// SI prefixes and their powers of ten. `da` precedes `d` so it is tried first.
const PREFIXES: &[(&str, i32)] = &[
    ("k", 3),
    ("m", -3),
    ("M", 6),
    ("G", 9),
    ("c", -2),
    ("u", -6),
    ("n", -9),
    ("da", 1),
    ("d", -1),
    ("h", 2),
    ("T", 12),
    ("p", -12),
    ("f", -15),
    ("P", 15),
    ("E", 18),
    ("a", -18),
    ("Z", 21),
    ("z", -21),
    ("Y", 24),
    ("y", -24),
    ("\u{b5}", -6),  // micro sign
    ("\u{3bc}", -6), // Greek small mu
];

/// Long names and common misspellings, used only for "did you mean" hints.
const ALIASES: &[(&str, &str)] = &[
    ("meter", "m"),
    ("metre", "m"),
    ("gram", "g"),
    ("kilogram", "kg"),
    ("kilo", "kg"),
    ("second", "s"),
    ("sec", "s"),
    ("ampere", "A"),
    ("amp", "A"),
    ("kelvin", "K"),
    ("mole", "mol"),
    ("candela", "cd"),
    ("hertz", "Hz"),
    ("newton", "N"),
    ("pascal", "Pa"),
    ("joule", "J"),
    ("watt", "W"),
    ("coulomb", "C"),
    ("volt", "V"),
    ("radian", "rad"),
    ("degree", "deg"),
    ("minute", "min"),
    ("hour", "h"),
    ("hr", "h"),
    ("d", "day"),
    ("liter", "L"),
    ("litre", "L"),
    ("l", "L"),
    ("ml", "mL"),
    ("inch", "in"),
    ("foot", "ft"),
    ("feet", "ft"),
    ("pound", "lb"),
    ("celsius", "degC"),
    ("fahrenheit", "degF"),
];

/// Exact power of ten for moderate exponents (correctly rounded for |e| <= 22).
fn pow10(e: i32) -> f64 {
    let mut p = 1.0_f64;
    for _ in 0..e.unsigned_abs().min(400) {
        p *= 10.0;
    }
    if e < 0 { 1.0 / p } else { p }
}

fn exact_symbol(s: &str) -> Option<&'static SymbolDef> {
    SYMBOLS.iter().find(|d| d.name == s)
}

/// Resolves a letter run: an exact symbol first, then prefix + prefixable symbol.
fn resolve_symbol(s: &str) -> Option<(&'static SymbolDef, i32)> {
    if let Some(d) = exact_symbol(s) {
        return Some((d, 0));
    }
    PREFIXES.iter().find_map(|&(p, e)| {
        let rest = s.strip_prefix(p)?;
        let d = exact_symbol(rest)?;
        d.prefixable.then_some((d, e))
    })
}

/// The closest known symbol to an unknown one, if any is close enough.
fn suggest(unknown: &str) -> Option<String> {
    let n = unknown.chars().count();
    if n == 0 || n > 32 {
        return None;
    }
    let lower = unknown.to_lowercase();
    let singular = lower.strip_suffix('s').unwrap_or(&lower);
    if let Some(&(_, to)) = ALIASES
        .iter()
        .find(|(from, _)| *from == lower || *from == singular)
    {
        return Some(to.to_string());
    }
    // Candidates in preference order: plain symbols, then prefixed forms (ASCII prefixes).
    let mut candidates: Vec<String> = SYMBOLS
        .iter()
        .filter(|d| d.name.is_ascii())
        .map(|d| d.name.to_string())
        .collect();
    for &(p, _) in PREFIXES.iter().filter(|(p, _)| p.is_ascii()) {
        for d in SYMBOLS.iter().filter(|d| d.prefixable && d.name.is_ascii()) {
            candidates.push(format!("{p}{}", d.name));
        }
    }
    let limit = match n {
        0..=3 => 1,
        4..=6 => 2,
        _ => 3,
    };
    candidates
        .into_iter()
        .filter_map(|c| {
            // A case-only difference is the best possible match.
            let key = if c.to_lowercase() == lower {
                0
            } else {
                2 * eel_runtime::registry::edit_distance(unknown, &c)
            };
            (key <= 2 * limit).then_some((key, c))
        })
        .min_by_key(|(key, _)| *key)
        .map(|(_, c)| c)
}

// ---------------------------------------------------------------------------------------
// Parser
// ---------------------------------------------------------------------------------------

/// Maximum nesting of parentheses (keeps recursion bounded on hostile input).
const MAX_DEPTH: usize = 32;
/// Largest accepted magnitude of an exponent numerator or denominator.
const MAX_EXPONENT: i64 = 1000;

/// An intermediate value: dimension and scale to SI.
#[derive(Clone, Copy)]
struct Q {
    dim: Dim,
    scale: f64,
}

struct Parser<'a> {
    src: &'a str,
    pos: usize,
    depth: usize,
    /// The first offset unit seen: (start, end, name, offset).
    offset_symbol: Option<(usize, usize, &'static str, f64)>,
}

fn starts_atom(c: char) -> bool {
    c == '(' || c == '%' || c.is_ascii_digit() || c.is_alphabetic()
}

fn check_scale(scale: f64, start: usize, end: usize) -> Result<f64, UnitError> {
    if scale.is_finite() && scale > 0.0 {
        Ok(scale)
    } else {
        Err(UnitError::new(
            start,
            end,
            "unit scale is out of the range of f64",
        ))
    }
}

impl Parser<'_> {
    fn peek(&self) -> Option<char> {
        self.src[self.pos..].chars().next()
    }

    fn bump(&mut self) -> Option<char> {
        let c = self.peek()?;
        self.pos += c.len_utf8();
        Some(c)
    }

    /// Skips whitespace and returns how many bytes were skipped.
    fn skip_ws(&mut self) -> usize {
        let start = self.pos;
        while self.peek().is_some_and(char::is_whitespace) {
            self.bump();
        }
        self.pos - start
    }

    /// Consumes a run of characters satisfying `f` and returns its start.
    fn take_while(&mut self, f: impl Fn(char) -> bool) -> usize {
        let start = self.pos;
        while self.peek().is_some_and(&f) {
            self.bump();
        }
        start
    }

    fn char_error(&self, what: &str) -> UnitError {
        match self.peek() {
            None => UnitError::new(
                self.src.len(),
                self.src.len(),
                format!("{what}, found the end"),
            ),
            Some(c) => {
                let e = self.pos + c.len_utf8();
                let err = UnitError::new(self.pos, e, format!("{what}, found `{c}`"));
                match c {
                    '.' | '\u{b7}' | '\u{d7}' | '\u{22c5}' => {
                        err.with_hint("multiply with `*` or a space, e.g. `N*m` or `N m`")
                    }
                    '\u{b0}' => {
                        err.with_hint("write `degC` for degrees Celsius or `deg` for angles")
                    }
                    '-' => err.with_hint("negative powers are written with `^`, e.g. `s^-1`"),
                    '^' => err.with_hint("`^` must follow a unit, e.g. `m^2`"),
                    _ => err,
                }
            }
        }
    }

    fn parse_product(&mut self) -> Result<Q, UnitError> {
        let mut acc = self.parse_factor()?;
        loop {
            let ws = self.skip_ws();
            let Some(c) = self.peek() else { break };
            let op_start = self.pos;
            let divide = match c {
                ')' => break,
                '*' | '/' => {
                    self.bump();
                    self.skip_ws();
                    if matches!(self.peek(), None | Some(')')) {
                        return Err(UnitError::new(
                            op_start,
                            op_start + 1,
                            format!("expected a unit after `{c}`"),
                        ));
                    }
                    c == '/'
                }
                c if ws > 0 && starts_atom(c) => false,
                '^' if ws == 0 => {
                    return Err(UnitError::new(self.pos, self.pos + 1, "repeated exponent")
                        .with_hint("use parentheses, e.g. `(m^2)^3`"));
                }
                _ => return Err(self.char_error("expected `*`, `/` or a space between factors")),
            };
            let rhs_start = self.pos;
            let rhs = self.parse_factor()?;
            let dim = if divide {
                acc.dim.checked_div(rhs.dim)
            } else {
                acc.dim.checked_mul(rhs.dim)
            };
            let dim = dim.ok_or_else(|| {
                UnitError::new(op_start, self.pos, "dimension exponent out of range")
            })?;
            let scale = if divide {
                acc.scale / rhs.scale
            } else {
                acc.scale * rhs.scale
            };
            acc = Q {
                dim,
                scale: check_scale(scale, rhs_start, self.pos)?,
            };
        }
        Ok(acc)
    }

    fn parse_factor(&mut self) -> Result<Q, UnitError> {
        self.skip_ws();
        let start = self.pos;
        let atom = self.parse_atom()?;
        let after_atom = self.pos;
        self.skip_ws();
        if self.peek() != Some('^') {
            self.pos = after_atom;
            return Ok(atom);
        }
        let caret = self.pos;
        self.bump();
        self.skip_ws();
        let exp_start = self.pos;
        let (num, den) = self.parse_exponent(caret)?;
        let exp_end = self.pos;
        let (n, d) = reduce(num, den)
            .ok_or_else(|| UnitError::new(exp_start, exp_end, "exponent has a zero denominator"))?;
        let dim = atom.dim.checked_pow(num, den).map_err(|e| match e {
            PowError::BadDenominator => UnitError::new(
                exp_start,
                exp_end,
                "only integer and half-integer exponents are supported",
            )
            .with_hint("the denominator of an exponent must be 1 or 2, e.g. `m^(1/2)`"),
            PowError::NotHalfInteger => UnitError::new(
                start,
                exp_end,
                "this power gives a dimension exponent that is not a multiple of 1/2",
            ),
            PowError::Overflow => UnitError::new(start, exp_end, "dimension exponent out of range"),
        })?;
        // n and d are bounded by MAX_EXPONENT, so the casts are lossless.
        let base = if d == 2 {
            atom.scale.sqrt()
        } else {
            atom.scale
        };
        let scale = check_scale(base.powi(n as i32), start, exp_end)?;
        Ok(Q { dim, scale })
    }

    /// Parses an exponent after `^` (whitespace already skipped): `2`, `-1`, `(1/2)`.
    fn parse_exponent(&mut self, caret: usize) -> Result<(i32, i32), UnitError> {
        let expected = |p: &Parser<'_>| {
            let end = p.pos.max(caret + 1);
            UnitError::new(caret, end, "expected an exponent after `^`")
                .with_hint("write e.g. `m^2`, `s^-1` or `m^(1/2)`")
        };
        if self.peek() == Some('(') {
            let open = self.pos;
            self.bump();
            self.skip_ws();
            let num = self.parse_signed_int().ok_or_else(|| expected(self))??;
            self.skip_ws();
            let mut den = 1;
            if self.peek() == Some('/') {
                self.bump();
                self.skip_ws();
                if self.peek().is_some_and(|c| c == '-' || c == '+') {
                    return Err(self.char_error("expected a positive denominator"));
                }
                den = self.parse_signed_int().ok_or_else(|| expected(self))??;
                self.skip_ws();
            }
            if self.peek() != Some(')') {
                if self.peek().is_none() {
                    return Err(UnitError::new(open, open + 1, "unclosed `(` in exponent"));
                }
                return Err(self.char_error("expected `)` to close the exponent"));
            }
            self.bump();
            Ok((num, den))
        } else {
            let num = self.parse_signed_int().ok_or_else(|| expected(self))??;
            Ok((num, 1))
        }
    }

    /// Parses `[+-]digits`; `None` (consuming nothing) if no digits follow.
    fn parse_signed_int(&mut self) -> Option<Result<i32, UnitError>> {
        let start = self.pos;
        let negative = match self.peek() {
            Some('-') => true,
            Some('+') => false,
            Some(c) if c.is_ascii_digit() => false,
            _ => return None,
        };
        if !self.peek().is_some_and(|c| c.is_ascii_digit()) {
            self.bump();
        }
        let digits_start = self.take_while(|c| c.is_ascii_digit());
        if self.pos == digits_start {
            self.pos = start;
            return None;
        }
        let digits = &self.src[digits_start..self.pos];
        let value = digits
            .parse::<i64>()
            .ok()
            .filter(|v| *v <= MAX_EXPONENT)
            .map(|v| if negative { -v } else { v });
        let Some(value) = value else {
            return Some(Err(UnitError::new(
                start,
                self.pos,
                "exponent is too large",
            )));
        };
        if self.peek() == Some('.') {
            let e = self.pos + 1;
            return Some(Err(UnitError::new(
                start,
                e,
                "exponents must be integers or fractions such as `(1/2)`",
            )));
        }
        // |value| <= MAX_EXPONENT fits in i32.
        Some(Ok(value as i32))
    }

    fn parse_atom(&mut self) -> Result<Q, UnitError> {
        let start = self.pos;
        let Some(c) = self.peek() else {
            return Err(self.char_error("expected a unit"));
        };
        match c {
            '(' => {
                if self.depth >= MAX_DEPTH {
                    return Err(UnitError::new(
                        start,
                        start + 1,
                        "parentheses nested too deeply",
                    ));
                }
                self.bump();
                self.skip_ws();
                match self.peek() {
                    None => return Err(UnitError::new(start, start + 1, "unclosed `(`")),
                    Some(')') => {
                        return Err(UnitError::new(start, self.pos + 1, "empty parentheses"));
                    }
                    _ => {}
                }
                self.depth += 1;
                let inner = self.parse_product()?;
                self.depth -= 1;
                self.skip_ws();
                if self.peek() != Some(')') {
                    return Err(UnitError::new(start, start + 1, "unclosed `(`"));
                }
                self.bump();
                Ok(inner)
            }
            '%' => {
                self.bump();
                Ok(Q {
                    dim: Dim::NONE,
                    scale: 0.01,
                })
            }
            c if c.is_ascii_digit() => {
                self.take_while(|c| c.is_ascii_digit());
                if &self.src[start..self.pos] == "1" {
                    Ok(Q {
                        dim: Dim::NONE,
                        scale: 1.0,
                    })
                } else {
                    Err(UnitError::new(
                        start,
                        self.pos,
                        "only the number `1` may appear in a unit, as in `1/s`",
                    ))
                }
            }
            c if c.is_alphabetic() => {
                self.take_while(char::is_alphabetic);
                let end = self.pos;
                let name = &self.src[start..end];
                // `m2` or `s-1`: a power written without `^`.
                let rest = &self.src[end..];
                let after_sign = rest.strip_prefix('-').unwrap_or(rest);
                if after_sign.starts_with(|c: char| c.is_ascii_digit()) {
                    let digits = after_sign
                        .find(|c: char| !c.is_ascii_digit())
                        .unwrap_or(after_sign.len());
                    let exp = &rest[..rest.len() - after_sign.len() + digits];
                    return Err(UnitError::new(
                        start,
                        end + exp.len(),
                        "missing `^` before the exponent",
                    )
                    .with_hint(format!("write `{name}^{exp}`")));
                }
                let Some((def, prefix_exp)) = resolve_symbol(name) else {
                    let err = UnitError::new(start, end, format!("unknown unit `{name}`"));
                    return Err(match suggest(name) {
                        Some(s) => err.with_hint(format!("did you mean `{s}`?")),
                        None => err,
                    });
                };
                if def.offset != 0.0 && self.offset_symbol.is_none() {
                    self.offset_symbol = Some((start, end, def.name, def.offset));
                }
                let scale = def.scale * pow10(def.exp10 + prefix_exp);
                Ok(Q {
                    dim: def.dim,
                    scale: check_scale(scale, start, end)?,
                })
            }
            _ => Err(self.char_error("expected a unit")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const L: usize = Dim::LENGTH;
    const M: usize = Dim::MASS;
    const T: usize = Dim::TIME;

    fn u(text: &str) -> Unit {
        match Unit::parse(text) {
            Ok(u) => u,
            Err(e) => panic!("`{text}` failed to parse: {e:?}"),
        }
    }

    fn err(text: &str) -> UnitError {
        match Unit::parse(text) {
            Ok(u) => panic!("`{text}` unexpectedly parsed as {u:?}"),
            Err(e) => e,
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * a.abs().max(b.abs())
    }

    fn assert_scale(text: &str, scale: f64) {
        let got = u(text).scale;
        assert!(close(got, scale), "`{text}`: scale {got}, expected {scale}");
    }

    fn same(a: &str, b: &str) {
        let (x, y) = (u(a), u(b));
        assert_eq!(x.dim, y.dim, "`{a}` vs `{b}`");
        assert!(
            close(x.scale, y.scale),
            "`{a}` {} vs `{b}` {}",
            x.scale,
            y.scale
        );
    }

    fn length() -> Dim {
        Dim::base(L)
    }
    fn mass() -> Dim {
        Dim::base(M)
    }
    fn time() -> Dim {
        Dim::base(T)
    }

    #[test]
    fn scales_of_prefixed_and_plain_units() {
        assert_scale("kPa", 1e3);
        assert_scale("mm", 1e-3);
        assert_scale("GPa", 1e9);
        assert_scale("MPa", 1e6);
        assert_scale("mPa", 1e-3);
        assert_scale("cm^2", 1e-4);
        assert_scale("km/h", 1.0 / 3.6);
        assert_scale("deg", std::f64::consts::PI / 180.0);
        assert_scale("kg", 1.0);
        assert_scale("g", 1e-3);
        assert_scale("mg", 1e-6);
        assert_scale("ug", 1e-9);
        assert_scale("\u{b5}m", 1e-6);
        assert_scale("\u{3bc}m", 1e-6);
        assert_scale("km", 1e3);
        assert_scale("cm", 1e-2);
        assert_scale("dam", 10.0);
        assert_scale("hPa", 100.0);
        assert_scale("kN", 1e3);
        assert_scale("kJ", 1e3);
        assert_scale("kW", 1e3);
        assert_scale("MW", 1e6);
        assert_scale("mA", 1e-3);
        assert_scale("kHz", 1e3);
        assert_scale("MHz", 1e6);
        assert_scale("mL", 1e-6);
        assert_scale("L", 1e-3);
        assert_scale("ms", 1e-3);
        assert_scale("mmol", 1e-3);
        assert_scale("kohm", 1e3);
        assert_scale("k\u{3a9}", 1e3);
        assert_scale("mbar", 100.0);
        assert_scale("min", 60.0);
        assert_scale("h", 3600.0);
        assert_scale("day", 86400.0);
        assert_scale("bar", 1e5);
        assert_scale("atm", 101_325.0);
        assert_scale("psi", 6_894.757_293_168_361);
        assert_scale("rpm", 1.0 / 60.0);
        assert_scale("in", 0.0254);
        assert_scale("ft", 0.3048);
        assert_scale("lb", 0.453_592_37);
        assert_scale("lbf", 4.448_221_615_260_5);
        assert_scale("%", 0.01);
        assert_scale("1", 1.0);
        assert_scale("rad", 1.0);
        assert_scale("sr", 1.0);
    }

    #[test]
    fn whole_symbols_win_over_prefix_readings() {
        assert_eq!(u("min").dim, time());
        assert_eq!(u("mol").dim, Dim::base(Dim::AMOUNT));
        assert_eq!(u("cd").dim, Dim::base(Dim::LUMINOUS_INTENSITY));
        assert_eq!(u("Pa").dim, u("N/m^2").dim);
        assert_eq!(u("ft").dim, length());
        assert_eq!(u("in").dim, length());
        assert_eq!(u("day").dim, time());
        assert_eq!(u("h").dim, time());
        // Units that take no prefix reject one.
        assert!(Unit::parse("kh").is_err());
        assert!(Unit::parse("mmin").is_err());
        assert!(Unit::parse("kdegC").is_err());
        assert!(Unit::parse("kkg").is_err());
    }

    #[test]
    fn dimensions_of_compound_units() {
        assert_eq!(u("kg/m^3").dim, mass().div(length().powi(3)));
        assert_eq!(u("m/s").dim, length().div(time()));
        assert_eq!(u("m/s^2").dim, length().div(time().powi(2)));
        assert_eq!(u("m^2").dim, length().powi(2));
        assert_eq!(u("%").dim, Dim::NONE);
        assert!(u("1").dim.is_dimensionless());
        assert!(u("deg").dim.is_dimensionless());
        assert!(u("rad").dim.is_dimensionless());
        assert_eq!(u("rpm").dim, u("Hz").dim);
        same("N*m", "J");
        same("N m", "J");
        same("  N   m ", "J");
        same("Hz", "1/s");
        same("Hz", "s^-1");
        same("1/s", "s^-1");
        same("(kg*m)/s^2", "N");
        same("kg*m/s^2", "N");
        same("kg m s^-2", "N");
        same("Pa", "N/m^2");
        same("W", "J/s");
        same("C", "A*s");
        same("V", "W/A");
        same("ohm", "V/A");
        same("\u{2126}", "ohm");
        same("mbar", "hPa");
        same("L", "dm^3");
        same("mL", "cm^3");
        same("m^(1/2)", "m^(2/4)");
        same("m^(+1)", "m");
        same("s^(-2/2)", "1/s");
        same("m ^ 2", "m^2");
        // Left to right: a/b*c == (a/b)*c, a/b/c == a/(b*c).
        same("m/s*kg", "(m/s)*kg");
        same("m/s/kg", "m/(s*kg)");
        same("m/s kg", "kg*m/s");
        same("((m))", "m");
        same("m^0", "1");
    }

    #[test]
    fn lbf_is_pound_times_standard_gravity() {
        let lbf = u("lbf");
        let lb = u("lb*m/s^2");
        assert_eq!(lbf.dim, lb.dim);
        assert!(close(lbf.scale, lb.scale * 9.806_65));
    }

    #[test]
    fn half_exponents_are_stored_exactly() {
        let k = u("MPa*m^(1/2)");
        assert!(close(k.scale, 1e6));
        // Pa = kg m^-1 s^-2, times m^(1/2): m^(-1/2) kg s^-2, doubled.
        assert_eq!(k.dim.twice_exponents(), [-1, 2, -4, 0, 0, 0, 0]);
        assert_eq!(k.dim.to_string(), "kg/(m^(1/2)*s^2)");
        let r = u("m^(1/2)");
        assert_eq!(r.dim.twice_exponents(), [1, 0, 0, 0, 0, 0, 0]);
        assert_eq!(r.dim.to_string(), "m^(1/2)");
        assert!(close(u("cm^(1/2)").scale, 0.1));
        assert!(close(u("km^(-3/2)").scale, 10f64.powf(-4.5)));
    }

    #[test]
    fn dimension_algebra() {
        let v = length().div(time());
        assert_eq!(v.mul(time()), length());
        assert_eq!(v * time(), length());
        assert_eq!(length() / time(), v);
        assert_eq!(v.powi(2), length().powi(2).div(time().powi(2)));
        assert_eq!(v.powi(0), Dim::NONE);
        assert_eq!(v.powi(-1), time().div(length()));
        assert_eq!(length().powi(2).sqrt(), Some(length()));
        let half = length().sqrt().unwrap();
        assert_eq!(half.twice_exponents(), [1, 0, 0, 0, 0, 0, 0]);
        assert_eq!(half.mul(half), length());
        assert_eq!(half.sqrt(), None);
        assert_eq!(length().pow_rational(3, 2).unwrap().twice_exponents()[L], 3);
        assert_eq!(length().pow_rational(-4, 2), Some(length().powi(-2)));
        assert_eq!(length().pow_rational(1, 3), None);
        assert_eq!(length().pow_rational(1, 0), None);
        assert_eq!(
            length().pow_rational(1, -2),
            length().sqrt().map(|d| d.powi(-1))
        );
        assert_eq!(length().pow_rational(i32::MAX, 1), None);
        assert_eq!(length().powi(i32::MAX).twice_exponents()[L], i16::MAX);
        assert_eq!(Dim::base(7), Dim::NONE);
        assert_eq!(Dim::default(), Dim::NONE);
        assert!(Dim::NONE.is_dimensionless());
        assert!(!length().is_dimensionless());
        assert!(Dim::NONE.sqrt().unwrap().is_dimensionless());
    }

    #[test]
    fn display_of_dim() {
        assert_eq!(Dim::NONE.to_string(), "1");
        assert_eq!(length().to_string(), "m");
        assert_eq!(u("N").dim.to_string(), "kg*m/s^2");
        assert_eq!(u("Pa").dim.to_string(), "kg/(m*s^2)");
        assert_eq!(u("Hz").dim.to_string(), "1/s");
        assert_eq!(u("1/(m*s)").dim.to_string(), "1/(m*s)");
        assert_eq!(u("kg/m^3").dim.to_string(), "kg/m^3");
        assert_eq!(u("V").dim.to_string(), "kg*m^2/(s^3*A)");
        assert_eq!(u("m^(-3/2)").dim.to_string(), "1/m^(3/2)");
        assert_eq!(u("K mol cd").dim.to_string(), "K*mol*cd");
        // Display round-trips through the parser.
        for t in [
            "N",
            "Pa",
            "V",
            "MPa*m^(1/2)",
            "1/(m*s)",
            "kg^(3/2)/s",
            "J/(mol*K)",
        ] {
            let d = u(t).dim;
            assert_eq!(u(&d.to_string()).dim, d, "{t}");
        }
    }

    #[test]
    fn display_unit_names() {
        assert_eq!(display_unit(u("kg*m/s^2").dim), "N");
        assert_eq!(display_unit(u("N/m^2").dim), "Pa");
        assert_eq!(display_unit(u("N*m").dim), "J");
        assert_eq!(display_unit(u("J/s").dim), "W");
        assert_eq!(display_unit(u("1/s").dim), "Hz");
        assert_eq!(display_unit(u("km/h").dim), "m/s");
        assert_eq!(display_unit(u("g/cm^3").dim), "kg/m^3");
        assert_eq!(display_unit(u("A*s").dim), "C");
        assert_eq!(display_unit(u("W/A").dim), "V");
        assert_eq!(display_unit(u("V/A").dim), "ohm");
        assert_eq!(display_unit(u("m/s^2").dim), "m/s^2");
        // Hz only for exactly s^-1.
        assert_eq!(display_unit(u("s^-2").dim), "1/s^2");
        assert_eq!(display_unit(Dim::NONE), "1");
        assert_eq!(display_unit(u("W/(m*K)").dim), "kg*m/(s^3*K)");
        assert_eq!(display_unit(u("MPa*m^(1/2)").dim), "kg/(m^(1/2)*s^2)");
        // Every name parses back to a unit of scale 1 and the same dimension.
        for (d, name) in eel_runtime::units::NAMED_DIMS {
            let p = u(name);
            assert_eq!(p.dim, d, "{name}");
            assert!(close(p.scale, 1.0), "{name}");
        }
    }

    #[test]
    fn offsets_only_for_lone_temperatures() {
        let c = u("degC");
        assert_eq!(c.dim, Dim::base(Dim::TEMPERATURE));
        assert!(close(c.to_si(25.0), 298.15));
        assert!(close(c.from_si(273.15), 0.0) || c.from_si(273.15) == 0.0);
        let f = u(" degF ");
        assert_eq!(f.text, "degF");
        assert!(close(f.to_si(32.0), 273.15));
        assert!(close(f.to_si(212.0), 373.15));
        assert!(close(f.from_si(f.to_si(-40.0)), -40.0));
        assert_eq!(u("K").offset, 0.0);
        assert_eq!(u("kPa").offset, 0.0);
        let e = err("degC/s");
        assert_eq!((e.start, e.end), (0, 4));
        assert!(e.hint.is_some());
        let e = err("kg*degC");
        assert_eq!((e.start, e.end), (3, 7));
        assert!(Unit::parse("degC^2").is_err());
        assert!(Unit::parse("(degC)").is_err());
        assert!(Unit::parse("degF*1").is_err());
        let k = u("kPa");
        assert!(close(k.to_si(2.0), 2000.0));
        assert!(close(k.from_si(2000.0), 2.0));
    }

    #[test]
    fn dimensionless_constructor() {
        let d = Unit::dimensionless();
        assert!(d.dim.is_dimensionless());
        assert_eq!((d.scale, d.offset, d.text.as_str()), (1.0, 0.0, "1"));
        let p = u("1");
        assert_eq!((p.dim, p.scale, p.offset), (d.dim, d.scale, d.offset));
    }

    #[test]
    fn unknown_symbols_suggest_a_fix() {
        let e = err("kgg");
        assert_eq!((e.start, e.end), (0, 3));
        assert!(e.message.contains("kgg"), "{}", e.message);
        assert_eq!(e.hint.as_deref(), Some("did you mean `kg`?"));
        let e = err("kg/m^3*kgg");
        assert_eq!((e.start, e.end), (7, 10));
        let e = err("KPa");
        assert_eq!(e.hint.as_deref(), Some("did you mean `kPa`?"));
        let e = err("hz");
        assert_eq!(e.hint.as_deref(), Some("did you mean `Hz`?"));
        let e = err("meters");
        assert_eq!(e.hint.as_deref(), Some("did you mean `m`?"));
        let e = err("lbs");
        assert!(e.hint.is_some());
        let e = err("qqqqqqqqqqqqq");
        assert_eq!(e.hint, None);
        let text = e.to_string();
        assert!(text.contains("qqqq"));
        let e = err("kgg");
        assert_eq!(e.to_string(), "unknown unit `kgg` (did you mean `kg`?)");
        let _: &dyn std::error::Error = &e;
    }

    #[test]
    fn syntax_errors_have_ranges() {
        let e = err("m^");
        assert_eq!((e.start, e.end), (1, 2));
        let e = err("m^(1/3)");
        assert_eq!((e.start, e.end), (2, 7));
        assert!(e.hint.is_some());
        let e = err("m^(1/0)");
        assert_eq!((e.start, e.end), (2, 7));
        let e = err("(m");
        assert_eq!((e.start, e.end), (0, 1));
        assert!(e.message.contains("unclosed"));
        let e = err("m)");
        assert_eq!((e.start, e.end), (1, 2));
        let e = err("");
        assert_eq!((e.start, e.end), (0, 0));
        let e = err("   ");
        assert_eq!((e.start, e.end), (0, 3));
        let e = err("m/");
        assert_eq!((e.start, e.end), (1, 2));
        let e = err("/s");
        assert_eq!((e.start, e.end), (0, 1));
        let e = err("m2");
        assert_eq!((e.start, e.end), (0, 2));
        assert_eq!(e.hint.as_deref(), Some("write `m^2`"));
        let e = err("s-1");
        assert_eq!(e.hint.as_deref(), Some("write `s^-1`"));
        let e = err("N.m");
        assert_eq!((e.start, e.end), (1, 2));
        assert!(e.hint.is_some());
        let e = err("10 m");
        assert_eq!((e.start, e.end), (0, 2));
        assert!(Unit::parse("()").is_err());
        assert!(Unit::parse("m^2^3").is_err());
        assert!(Unit::parse("m^2.5").is_err());
        assert!(Unit::parse("m^(1/-2)").is_err());
        assert!(Unit::parse("m^99999999999999999999").is_err());
        assert!(Unit::parse("m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000*m^1000").is_err());
        assert!(Unit::parse("(ym^1000)").is_err());
        assert!(Unit::parse("m(s)").is_err());
        assert!(Unit::parse("\u{b0}C").is_err());
        let deep = format!("{}m{}", "(".repeat(100), ")".repeat(100));
        assert!(Unit::parse(&deep).is_err());
        let ok = format!("{}m{}", "(".repeat(10), ")".repeat(10));
        assert_eq!(u(&ok).dim, length());
    }

    const VALID: &[&str] = &[
        "m",
        "kPa",
        "kg/m^3",
        "m/s",
        "N*m",
        "N m",
        "1/s",
        "s^-1",
        "m^2",
        "m^(1/2)",
        "(kg*m)/s^2",
        "%",
        "1",
        "MPa*m^(1/2)",
        "km/h",
        "degC",
        "\u{b5}m",
        "k\u{3a9}",
        "W/(m^2*K)",
        "J/(kg K)",
        "m^(-3/2) s^+2",
        " ( kg ) ^ 2 / ( s ^ (1 / 2) ) ",
    ];

    fn check_no_panic(text: &str) {
        if let Err(e) = Unit::parse(text) {
            assert!(e.start <= e.end && e.end <= text.len(), "`{text}`: {e:?}");
            assert!(text.is_char_boundary(e.start) && text.is_char_boundary(e.end));
            assert!(!e.message.is_empty());
        }
    }

    #[test]
    fn fuzz_prefixes_and_deletions_never_panic() {
        for &t in VALID {
            u(t);
            let bounds: Vec<usize> = t.char_indices().map(|(i, _)| i).chain([t.len()]).collect();
            for &b in &bounds {
                check_no_panic(&t[..b]);
                check_no_panic(&t[b..]);
            }
            for w in bounds.windows(2) {
                let deleted = format!("{}{}", &t[..w[0]], &t[w[1]..]);
                check_no_panic(&deleted);
                for c in ['(', ')', '^', '/', '*', '-', ' ', '1', '2', 'k', '\u{b5}'] {
                    let replaced = format!("{}{c}{}", &t[..w[0]], &t[w[1]..]);
                    check_no_panic(&replaced);
                }
            }
        }
    }
}
