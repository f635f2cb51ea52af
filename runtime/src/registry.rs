//! The operator registry: operators by name with their signatures (input names, typed
//! configuration attributes with defaults), so that the language and user code can build
//! operators without knowing their Rust types. `stdlib` and user programs add to it.

pub use crate::attrs::{Attr, AttrKind, Attrs};
use crate::error::OpError;
use crate::operator::Operator;
use std::collections::BTreeMap;
use std::fmt;
use std::sync::Arc;

/// One declared attribute of an operator.
#[derive(Clone, Debug)]
pub struct AttrSpec {
    /// Name.
    pub name: &'static str,
    /// Kind.
    pub kind: AttrKind,
    /// Default; `None` makes the attribute required.
    pub default: Option<Attr>,
    /// The unit a value may be written with ([`AttrUnit`]; default: none).
    pub unit: AttrUnit,
}

/// The unit of a numeric attribute, as the language checks it. The operator always
/// receives SI numbers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AttrUnit {
    /// A plain number (a value with a unit is an error).
    #[default]
    None,
    /// A quantity of this dimension: a value with a unit must have it and is converted to
    /// SI; a plain number is read as SI.
    Is(crate::units::Dim),
    /// Any unit, which the operator's (first) output takes: `full(shape, value = 2 [m])`
    /// is in metres. All such attributes of a call must agree (a plain number agrees with
    /// any).
    Output,
}

impl AttrSpec {
    /// A required attribute.
    pub fn required(name: &'static str, kind: AttrKind) -> Self {
        AttrSpec {
            name,
            kind,
            default: None,
            unit: AttrUnit::None,
        }
    }

    /// An attribute with a default.
    pub fn optional(name: &'static str, kind: AttrKind, default: Attr) -> Self {
        AttrSpec {
            name,
            kind,
            default: Some(default),
            unit: AttrUnit::None,
        }
    }

    /// The same attribute with a unit ([`AttrUnit`]).
    pub fn with_unit(mut self, unit: AttrUnit) -> Self {
        self.unit = unit;
        self
    }
}

/// How many tensor inputs an operator takes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Arity {
    /// Exactly these named inputs.
    Fixed(Vec<&'static str>),
    /// Any number of inputs, at least this many.
    Variadic(usize),
    /// These named inputs, of which the first `required` must be given and the others
    /// may be left out from the end (an operator that takes an input in place of an
    /// attribute's default, say).
    Optional {
        /// The input names, in order.
        names: Vec<&'static str>,
        /// How many of them must be given.
        required: usize,
    },
}

impl Arity {
    /// The inputs as a signature shows them: `a, b` (fixed), `x... (at least n)`,
    /// `a, [b]` (optional ones in brackets).
    pub fn text(&self) -> String {
        match self {
            Arity::Fixed(names) => names.join(", "),
            Arity::Variadic(min) => format!("x... (at least {min})"),
            Arity::Optional { names, required } => names
                .iter()
                .enumerate()
                .map(|(i, n)| {
                    if i < *required {
                        n.to_string()
                    } else {
                        format!("[{n}]")
                    }
                })
                .collect::<Vec<_>>()
                .join(", "),
        }
    }

    /// The name of input `i`, if the inputs are named.
    pub fn name(&self, i: usize) -> Option<&'static str> {
        match self {
            Arity::Fixed(names) | Arity::Optional { names, .. } => names.get(i).copied(),
            Arity::Variadic(_) => None,
        }
    }

    /// The most inputs a call may give (`None`: any number).
    pub fn max(&self) -> Option<usize> {
        match self {
            Arity::Fixed(names) | Arity::Optional { names, .. } => Some(names.len()),
            Arity::Variadic(_) => None,
        }
    }

    /// The fewest inputs a call must give.
    pub fn min(&self) -> usize {
        match self {
            Arity::Fixed(names) => names.len(),
            Arity::Variadic(min) => *min,
            Arity::Optional { required, .. } => *required,
        }
    }
}

/// Builds an operator from validated attributes.
pub type Constructor = Arc<dyn Fn(&Attrs) -> Result<Arc<dyn Operator>, OpError> + Send + Sync>;

/// A registered operator: its signature, documentation, and constructor.
#[derive(Clone)]
pub struct OpInfo {
    /// Registry name.
    pub name: String,
    /// One-line description.
    pub summary: String,
    /// Tensor inputs.
    pub inputs: Arity,
    /// Configuration attributes.
    pub attrs: Vec<AttrSpec>,
    /// Names of the outputs of a multi-output operator (`sol.displacement`); empty for
    /// operators with one output.
    pub outputs: Vec<&'static str>,
    /// How the inputs' and outputs' units relate (checked by the compiler).
    pub units: crate::units::Units,
    constructor: Constructor,
}

impl fmt::Debug for OpInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("OpInfo")
            .field("name", &self.name)
            .field("inputs", &self.inputs)
            .field("attrs", &self.attrs)
            .finish()
    }
}

impl OpInfo {
    /// A registry entry.
    pub fn new(
        name: &str,
        summary: &str,
        inputs: Arity,
        attrs: Vec<AttrSpec>,
        constructor: impl Fn(&Attrs) -> Result<Arc<dyn Operator>, OpError> + Send + Sync + 'static,
    ) -> Self {
        OpInfo {
            name: name.to_string(),
            summary: summary.to_string(),
            inputs,
            attrs,
            outputs: Vec::new(),
            units: crate::units::Units::Undeclared,
            constructor: Arc::new(constructor),
        }
    }

    /// Names the outputs of a multi-output operator, builder style.
    pub fn with_outputs(mut self, names: &[&'static str]) -> Self {
        self.outputs = names.to_vec();
        self
    }

    /// Declares the operator's units, builder style.
    pub fn with_units(mut self, units: crate::units::Units) -> Self {
        self.units = units;
        self
    }

    /// Declares a unit signature (per input, per output), builder style.
    pub fn with_unit_sig(
        self,
        inputs: &[crate::units::InUnit],
        outputs: &[crate::units::OutUnit],
    ) -> Self {
        self.with_units(crate::units::Units::Sig(crate::units::UnitSig::new(
            inputs, outputs,
        )))
    }

    /// Checks attribute names and kinds, fills defaults, and constructs the operator.
    pub fn build(&self, attrs: &Attrs) -> Result<Arc<dyn Operator>, OpError> {
        let mut full = Attrs::new();
        for (name, value) in attrs.iter() {
            let Some(spec) = self.attrs.iter().find(|s| s.name == name) else {
                let names: Vec<&str> = self.attrs.iter().map(|s| s.name).collect();
                let hint = closest(name, names.iter().copied())
                    .map(|s| format!(" (did you mean `{s}`?)"))
                    .unwrap_or_default();
                return Err(OpError::invalid(
                    &self.name,
                    format!("unknown attribute `{name}`{hint}"),
                ));
            };
            let v = value.clone().coerce(spec.kind).ok_or_else(|| {
                OpError::invalid(
                    &self.name,
                    format!(
                        "attribute `{name}` must be {}, got {}",
                        spec.kind.with_article(),
                        value
                    ),
                )
            })?;
            full.set(name, v);
        }
        for spec in &self.attrs {
            if full.get(spec.name).is_none() {
                match &spec.default {
                    Some(d) => full.set(spec.name, d.clone()),
                    None => {
                        return Err(OpError::invalid(
                            &self.name,
                            format!("missing required attribute `{}` ({})", spec.name, spec.kind),
                        ));
                    }
                }
            }
        }
        (self.constructor)(&full)
    }
}

/// Operators by name. Iteration is in name order (deterministic).
#[derive(Clone, Debug, Default)]
pub struct Registry {
    ops: BTreeMap<String, OpInfo>,
}

impl Registry {
    /// An empty registry.
    pub fn new() -> Self {
        Registry::default()
    }

    /// Adds an operator; a name that is already taken is an error.
    pub fn register(&mut self, info: OpInfo) -> Result<(), OpError> {
        if self.ops.contains_key(&info.name) {
            return Err(OpError::invalid(
                &info.name,
                "an operator of this name is already registered",
            ));
        }
        self.ops.insert(info.name.clone(), info);
        Ok(())
    }

    /// Declares the units of a registered operator (for a family that states its units
    /// in one place after registering).
    pub fn declare_units(&mut self, name: &str, units: crate::units::Units) -> Result<(), OpError> {
        let info = self
            .ops
            .get_mut(name)
            .ok_or_else(|| OpError::invalid(name, "units declared for an unregistered operator"))?;
        info.units = units;
        Ok(())
    }

    /// The entries, mutably (to amend a registration, e.g. its units).
    pub fn iter_mut(&mut self) -> impl Iterator<Item = &mut OpInfo> {
        self.ops.values_mut()
    }

    /// The entry for `name`, or an error with a close name as a hint.
    pub fn get(&self, name: &str) -> Result<&OpInfo, OpError> {
        self.ops.get(name).ok_or_else(|| OpError::UnknownOperator {
            name: name.to_string(),
            suggestion: closest(name, self.ops.keys().map(|s| s.as_str())).map(str::to_string),
        })
    }

    /// Builds operator `name` with `attrs`.
    pub fn build(&self, name: &str, attrs: &Attrs) -> Result<Arc<dyn Operator>, OpError> {
        self.get(name)?.build(attrs)
    }

    /// All entries in name order.
    pub fn iter(&self) -> impl Iterator<Item = &OpInfo> {
        self.ops.values()
    }

    /// Number of registered operators.
    pub fn len(&self) -> usize {
        self.ops.len()
    }

    /// Whether nothing is registered.
    pub fn is_empty(&self) -> bool {
        self.ops.is_empty()
    }
}

/// The longest name [`closest`] looks for a suggestion for (in characters).
pub const SUGGEST_MAX: usize = 256;

/// Levenshtein edit distance.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// The candidate closest to `name` within an edit distance of a third of its length
/// (at least 1), first in iteration order on ties. Names longer than [`SUGGEST_MAX`]
/// characters get no suggestion, and a candidate whose length differs by more than the
/// limit is skipped before any distance is computed (the distance is at least the length
/// difference), so the cost stays bounded on any input.
pub fn closest<'a>(name: &str, candidates: impl Iterator<Item = &'a str>) -> Option<&'a str> {
    let len = name.chars().count();
    if len > SUGGEST_MAX {
        return None;
    }
    let limit = (len / 3).max(1);
    let mut best: Option<(usize, &str)> = None;
    for c in candidates {
        if c.chars().count().abs_diff(len) > limit {
            continue;
        }
        let d = edit_distance(name, c);
        if d <= limit && best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, c));
        }
    }
    best.map(|(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suggestions_are_bounded_on_huge_names() {
        let huge = "x".repeat(65_536);
        let long_candidate = "x".repeat(65_530);
        // Above SUGGEST_MAX: no distance is computed (the unbounded one took 11 s here).
        assert_eq!(
            closest(
                &huge,
                ["sum", "matmul", long_candidate.as_str()].into_iter()
            ),
            None
        );
        assert_eq!(
            closest("matmull", ["sum", "matmul"].into_iter()),
            Some("matmul")
        );
        // Length filter: "ab" vs "abcdef" differ by 4 > limit 0 -> skipped.
        assert_eq!(
            closest("abcdef", ["ab", "abcdex"].into_iter()),
            Some("abcdex")
        );
    }

    #[test]
    fn unknown_names_get_suggestions() {
        let r = Registry::with_primitives();
        let e = r.get("matmull").unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown operator `matmull` (did you mean `matmul`?)"
        );
        let e = r
            .build("sum", &Attrs::new().with("axis", Attr::Ints(vec![0])))
            .unwrap_err();
        assert!(e.to_string().contains("did you mean `axes`"), "{e}");
        let e = r
            .build("sum", &Attrs::new().with("axes", Attr::Str("x".into())))
            .unwrap_err();
        assert!(e.to_string().contains("must be a list of integers"), "{e}");
    }

    #[test]
    fn registering_twice_is_an_error() {
        let mut r = Registry::with_primitives();
        let info = r.get("sin").unwrap().clone();
        assert!(r.register(info).is_err());
    }
}
