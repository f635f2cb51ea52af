//! Lowering of `load(path)`: a compile-time constant read from a data file (CSV, JSON or
//! `.npy`, see [`crate::data`]), the path relative to the `.eel` file that holds the call.
//! The value is dimensionless; a unit comes from a product (`load("t.csv") * 1 [m]`).
use super::*;

impl Lowerer<'_> {
    pub(super) fn load_call(&mut self, scope: &mut Scope, args: &[Arg], span: Span) -> R<Val> {
        let usage = "`load` takes one argument, the path of a data file: `load(\"table.csv\")`";
        let [arg] = args else {
            self.err(
                Diagnostic::error(
                    span,
                    format!("`load` takes 1 argument, {} given", args.len()),
                )
                .with_hint(usage),
            );
            return Err(Reported);
        };
        if let Some(name) = &arg.name {
            self.err(
                Diagnostic::error(name.span, format!("`load` has no argument `{}`", name.name))
                    .with_hint(usage),
            );
            return Err(Reported);
        }
        let (path, file) = match self.value(scope, &arg.value)? {
            Val::Str(s, file) => (s, file),
            _ => {
                self.err(
                    Diagnostic::error(
                        arg.value.span,
                        "the argument of `load` must be a string, the path of a data file",
                    )
                    .with_label("not a string")
                    .with_hint(usage),
                );
                return Err(Reported);
            }
        };
        let resolved = self.resolve(&path, file);
        let data = match crate::data::load(Path::new(&resolved), max_elements()) {
            Ok(d) => d,
            Err(e) => {
                self.err(
                    Diagnostic::error(span, format!("cannot load `{resolved}`: {e}"))
                        .with_label("in this `load`"),
                );
                return Err(Reported);
            }
        };
        let shape = Shape::new(&data.shape);
        self.check_size(&shape, span, "the data of `load`")?;
        let t = match Tensor::new(shape, data.values) {
            Ok(t) => t,
            Err(e) => {
                self.err(Diagnostic::error(
                    span,
                    format!("cannot load `{resolved}`: {e}"),
                ));
                return Err(Reported);
            }
        };
        self.konst_value(t, Dim::NONE, span, 1.0).map(Val::T)
    }
}
