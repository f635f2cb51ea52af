//! A compiled sub-program used as one operator: y = P(x). Forward evaluates the inner
//! program; the derivatives are the inner program's own reverse and forward sweeps, from
//! the inner evaluator kept as saved state. This is how components become reusable
//! functions, and the pattern that implicit solves and time loops build on (an operator
//! with a program inside).

use crate::error::{EvalError, GraphError, OpError};
use crate::eval::Evaluator;
use crate::graph::{Graph, Value};
use crate::operator::{DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses};
use crate::program::Program;
use crate::shape::Shape;
use crate::tensor::Tensor;
use std::sync::{Arc, Mutex};

/// Calls a compiled program on its inputs; every program output is an operator output.
#[derive(Debug)]
pub struct Call {
    name: String,
    prog: Arc<Program>,
    /// A spare evaluator for evaluations without derivatives.
    spare: Mutex<Option<Evaluator>>,
}

impl Call {
    /// An operator named `name` evaluating `prog`.
    pub fn new(name: &str, prog: Arc<Program>) -> Self {
        Call {
            name: name.to_string(),
            prog,
            spare: Mutex::new(None),
        }
    }

    fn inner_err(&self, e: EvalError) -> OpError {
        OpError::numerical(&self.name, format!("inner program failed: {e}"))
    }
}

impl Operator for Call {
    fn name(&self) -> &str {
        &self.name
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        check_program_inputs(&self.name, &self.prog, inputs)?;
        Ok(self.prog.outputs().map(|(_, s)| s.clone()).collect())
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let owned: Vec<Tensor> = inputs.iter().map(|t| (*t).clone()).collect();
        if save {
            let mut ev = self.prog.evaluator();
            let wrt: Vec<usize> = (0..self.prog.n_inputs()).collect();
            let of: Vec<usize> = (0..self.prog.n_outputs()).collect();
            let out = ev
                .linearize(&owned, &wrt, &of)
                .map_err(|e| self.inner_err(e))?;
            for (o, t) in outputs.iter_mut().zip(out) {
                *o = t;
            }
            return Ok(Some(Box::new(Mutex::new(ev))));
        }
        let mut slot = self.spare.lock().unwrap_or_else(|p| p.into_inner());
        let ev = slot.get_or_insert_with(|| self.prog.evaluator());
        let out = ev.eval(&owned).map_err(|e| self.inner_err(e))?;
        for (o, t) in outputs.iter_mut().zip(out) {
            *o = t;
        }
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        _wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let ev = args.saved::<Mutex<Evaluator>>()?;
        let mut ev = ev.lock().unwrap_or_else(|p| p.into_inner());
        let w: Vec<Tensor> = cot.iter_mut().map(std::mem::take).collect();
        let g = ev.vjp(&w).map_err(|e| self.inner_err(e))?;
        Ok(g.into_iter().map(Some).collect())
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let ev = args.saved::<Mutex<Evaluator>>()?;
        let mut ev = ev.lock().unwrap_or_else(|p| p.into_inner());
        let v: Vec<Tensor> = tan
            .iter()
            .enumerate()
            .map(|(i, t)| {
                t.map_or_else(|| Tensor::zeros(args.input_shape(i).clone()), |t| t.clone())
            })
            .collect();
        Ok(ev.jvp(&v).map_err(|e| self.inner_err(e))?.into())
    }

    fn has_jvp(&self) -> bool {
        // Forward mode works if every inner instruction has it.
        self.prog.instrs.iter().all(|i| i.op.has_jvp())
    }

    fn foldable(&self) -> bool {
        true
    }
}

/// Checks that `inputs` match the inputs of `prog` in number and shapes (for operators
/// that hold a sub-program; `op` names the operator in the error).
pub(crate) fn check_program_inputs(
    op: &str,
    prog: &Program,
    inputs: &[&Shape],
) -> Result<(), OpError> {
    let want: Vec<&Shape> = prog.inputs().map(|(_, s)| s).collect();
    if inputs.len() != want.len() {
        return Err(OpError::arity(op, want.len().to_string(), inputs.len()));
    }
    for (i, (got, want)) in inputs.iter().zip(&want).enumerate() {
        if got != want {
            return Err(OpError::shape(
                op,
                inputs,
                format!("input {i} must have shape {want}"),
            ));
        }
    }
    Ok(())
}

impl Graph {
    /// Adds a node that evaluates `prog` on `inputs` (a reusable component).
    pub fn call_program(
        &mut self,
        name: &str,
        prog: Arc<Program>,
        inputs: &[Value],
    ) -> Result<Vec<Value>, GraphError> {
        self.apply(Arc::new(Call::new(name, prog)), inputs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::tests::check_op;

    #[test]
    fn a_called_program_differentiates_like_its_body() {
        let mut inner = Graph::new();
        let x = inner.input("x", [3]).unwrap();
        let a = inner.input("a", []).unwrap();
        let s = inner.sin(x).unwrap();
        let y = inner.mul(s, a).unwrap();
        let n = inner.norm(y, &[], false).unwrap();
        inner.output("y", y).unwrap();
        inner.output("n", n).unwrap();
        let prog = inner.compile().unwrap();
        let call = Arc::new(Call::new("component", prog));
        check_op(
            call.clone(),
            &[Tensor::vector(&[0.1, 0.5, -1.0]), Tensor::scalar(1.5)],
            "call",
        );

        // Used twice in an outer graph, as a component.
        let mut g = Graph::new();
        let x = g.input("x", [3]).unwrap();
        let a = g.input("a", []).unwrap();
        let o1 = g.apply(call.clone(), &[x, a]).unwrap();
        let o2 = g.apply(call, &[o1[0], o1[1]]).unwrap();
        g.output("n", o2[1]).unwrap();
        let outer = g.compile().unwrap();
        let r = crate::check_program(
            &outer,
            &[Tensor::vector(&[0.1, 0.5, -1.0]), Tensor::scalar(1.5)],
            &[0, 1],
            &[0],
            &Default::default(),
        )
        .unwrap();
        r.verify_both_modes(1e-6, 1e-12).unwrap();
    }

    #[test]
    fn wrong_input_shapes_are_reported() {
        let mut inner = Graph::new();
        let x = inner.input("x", [3]).unwrap();
        inner.output("y", x).unwrap();
        let prog = inner.compile().unwrap();
        let mut g = Graph::new();
        let z = g.input("z", [4]).unwrap();
        let e = g.call_program("f", prog, &[z]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "f: incompatible shapes [4]: input 0 must have shape [3]"
        );
    }
}
