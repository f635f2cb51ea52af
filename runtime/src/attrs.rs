//! Operator configuration arguments: [`Attr`] values, their [`AttrKind`]s and the named
//! set [`Attrs`] an operator is built from (the bottom of the operator contract, used by
//! the registry, the unit rules and every operator constructor).

use crate::error::OpError;
use std::collections::BTreeMap;
use std::fmt;

/// A configuration argument of an operator.
#[derive(Clone, Debug, PartialEq)]
pub enum Attr {
    /// An integer.
    Int(i64),
    /// A real number.
    Float(f64),
    /// A flag.
    Bool(bool),
    /// A string.
    Str(String),
    /// A list of integers.
    Ints(Vec<i64>),
    /// A list of reals.
    Floats(Vec<f64>),
}

/// The kind of an [`Attr`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AttrKind {
    /// [`Attr::Int`].
    Int,
    /// [`Attr::Float`] (integers are accepted and converted).
    Float,
    /// [`Attr::Bool`].
    Bool,
    /// [`Attr::Str`].
    Str,
    /// [`Attr::Ints`] (a single integer is accepted as a list of one).
    Ints,
    /// [`Attr::Floats`] (integers are accepted and converted).
    Floats,
    /// A file path, held as an [`Attr::Str`]. The language resolves a relative path
    /// against the directory of the `.eel` file in which the string is written; from Rust
    /// it is used as given (relative to the current directory).
    Path,
}

impl AttrKind {
    /// "an integer", "a number", ...
    pub fn with_article(&self) -> String {
        let s = self.to_string();
        if s.starts_with(['a', 'e', 'i', 'o', 'u']) {
            format!("an {s}")
        } else {
            format!("a {s}")
        }
    }
}

impl fmt::Display for Attr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Attr::Int(i) => write!(f, "{i}"),
            Attr::Float(x) => write!(f, "{x:?}"),
            Attr::Bool(b) => write!(f, "{b}"),
            Attr::Str(s) => write!(f, "{s:?}"),
            Attr::Ints(v) => write!(f, "{v:?}"),
            Attr::Floats(v) => write!(f, "{v:?}"),
        }
    }
}

impl fmt::Display for AttrKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            AttrKind::Int => "integer",
            AttrKind::Float => "number",
            AttrKind::Bool => "boolean",
            AttrKind::Str => "string",
            AttrKind::Ints => "list of integers",
            AttrKind::Floats => "list of numbers",
            AttrKind::Path => "path",
        };
        f.write_str(s)
    }
}

impl Attr {
    pub(crate) fn coerce(self, kind: AttrKind) -> Option<Attr> {
        Some(match (self, kind) {
            (a @ Attr::Int(_), AttrKind::Int) => a,
            (Attr::Int(i), AttrKind::Float) => Attr::Float(i as f64),
            (a @ Attr::Float(_), AttrKind::Float) => a,
            (a @ Attr::Bool(_), AttrKind::Bool) => a,
            (a @ Attr::Str(_), AttrKind::Str | AttrKind::Path) => a,
            (a @ Attr::Ints(_), AttrKind::Ints) => a,
            (Attr::Int(i), AttrKind::Ints) => Attr::Ints(vec![i]),
            (a @ Attr::Floats(_), AttrKind::Floats) => a,
            (Attr::Ints(v), AttrKind::Floats) => {
                Attr::Floats(v.iter().map(|&i| i as f64).collect())
            }
            (Attr::Float(x), AttrKind::Floats) => Attr::Floats(vec![x]),
            (Attr::Int(i), AttrKind::Floats) => Attr::Floats(vec![i as f64]),
            _ => return None,
        })
    }
}

/// Named configuration arguments, ordered by name.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Attrs(BTreeMap<String, Attr>);

impl Attrs {
    /// No attributes.
    pub fn new() -> Self {
        Attrs::default()
    }

    /// Adds (or replaces) an attribute, builder style.
    pub fn with(mut self, name: &str, value: Attr) -> Self {
        self.0.insert(name.to_string(), value);
        self
    }

    /// Sets an attribute.
    pub fn set(&mut self, name: &str, value: Attr) {
        self.0.insert(name.to_string(), value);
    }

    /// The raw attribute.
    pub fn get(&self, name: &str) -> Option<&Attr> {
        self.0.get(name)
    }

    /// Iterates in name order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Attr)> {
        self.0.iter().map(|(k, v)| (k.as_str(), v))
    }

    fn missing(op: &str, name: &str, kind: &str) -> OpError {
        let article = if kind.starts_with(['a', 'e', 'i', 'o', 'u']) {
            "an"
        } else {
            "a"
        };
        OpError::invalid(op, format!("attribute `{name}` must be {article} {kind}"))
    }

    /// An integer attribute.
    pub fn int(&self, op: &str, name: &str) -> Result<i64, OpError> {
        match self.0.get(name) {
            Some(Attr::Int(i)) => Ok(*i),
            _ => Err(Self::missing(op, name, "integer")),
        }
    }

    /// A real attribute (integers accepted).
    pub fn float(&self, op: &str, name: &str) -> Result<f64, OpError> {
        match self.0.get(name) {
            Some(Attr::Float(x)) => Ok(*x),
            Some(Attr::Int(i)) => Ok(*i as f64),
            _ => Err(Self::missing(op, name, "number")),
        }
    }

    /// A boolean attribute.
    pub fn bool(&self, op: &str, name: &str) -> Result<bool, OpError> {
        match self.0.get(name) {
            Some(Attr::Bool(b)) => Ok(*b),
            _ => Err(Self::missing(op, name, "boolean")),
        }
    }

    /// A string attribute.
    pub fn str(&self, op: &str, name: &str) -> Result<&str, OpError> {
        match self.0.get(name) {
            Some(Attr::Str(s)) => Ok(s),
            _ => Err(Self::missing(op, name, "string")),
        }
    }

    /// A list-of-integers attribute (a single integer is a list of one).
    pub fn ints(&self, op: &str, name: &str) -> Result<Vec<i64>, OpError> {
        match self.0.get(name) {
            Some(Attr::Ints(v)) => Ok(v.clone()),
            Some(Attr::Int(i)) => Ok(vec![*i]),
            _ => Err(Self::missing(op, name, "list of integers")),
        }
    }

    /// A list-of-reals attribute.
    pub fn floats(&self, op: &str, name: &str) -> Result<Vec<f64>, OpError> {
        match self
            .0
            .get(name)
            .cloned()
            .and_then(|a| a.coerce(AttrKind::Floats))
        {
            Some(Attr::Floats(v)) => Ok(v),
            _ => Err(Self::missing(op, name, "list of numbers")),
        }
    }
}
