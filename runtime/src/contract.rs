//! The operator contract in one path: everything an operator author implements and uses
//! (the trait, its derivative arguments, tensors, shapes, errors, attributes, the
//! registration with its unit declarations), so that an operator family imports
//! `eel_runtime::contract::*` and nothing compiler-side. `docs/adding-an-operator.md`
//! walks through it; `docs/ARCHITECTURE.md` states the layering it keeps.

pub use crate::attrs::{Attr, AttrKind, Attrs};
pub use crate::error::OpError;
pub use crate::operator::{
    DerivArgs, InputCotangents, InputUse, Operator, OutputTangents, Pool, Saved, Uses, expect_arity,
};
pub use crate::registry::{Arity, AttrSpec, OpInfo, Registry};
pub use crate::shape::Shape;
pub use crate::tensor::Tensor;
pub use crate::units::{Dim, FaultKind, InUnit, OutUnit, UnitFault, UnitRule, UnitSig, Units};
