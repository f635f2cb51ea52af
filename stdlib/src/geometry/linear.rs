//! Operators that are fixed linear maps of control points: `Y = B X` with a constant
//! sparse map `B` ([`LinearKernel`]) (evaluation of a B-spline at fixed parametric coordinates,
//! an FFD embedding, a mesh), and constants (a volume's control points).
//!
//! Forward `Y = B X`; vjp `X̄ = Bᵀ Ȳ`; jvp `Ẏ = B Ẋ`. The derivatives read nothing
//! (`Uses::NONE`): the map is the derivative.

use super::sparse::LinearKernel;
use eel_runtime::operator::{DerivArgs, InputCotangents, OutputTangents, Saved, Uses};
use eel_runtime::{OpError, Operator, Shape, Tensor};
use std::fmt;
use std::sync::Arc;

/// `Y = B X` for a constant sparse `B`, with `width` coordinates per row of `X` and `Y`.
#[derive(Clone)]
pub struct LinearMap {
    name: String,
    what: &'static str,
    input: Shape,
    output: Shape,
    width: usize,
    map: Arc<dyn LinearKernel>,
}

impl fmt::Debug for LinearMap {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LinearMap")
            .field("name", &self.name)
            .field("input", &self.input)
            .field("output", &self.output)
            .field("nnz", &self.map.nnz())
            .finish()
    }
}

impl LinearMap {
    /// The operator `name` mapping tensors of shape `input` (`map.cols() * width`
    /// elements) to `output` (`map.rows() * width` elements).
    pub fn new(
        name: &str,
        map: Arc<dyn LinearKernel>,
        width: usize,
        input: Shape,
        output: Shape,
    ) -> Result<Self, OpError> {
        if input.numel() != map.cols() * width || output.numel() != map.rows() * width {
            return Err(OpError::invalid(
                name,
                format!(
                    "a {} x {} map with {width} coordinates does not take {input} to {output}",
                    map.rows(),
                    map.cols()
                ),
            ));
        }
        Ok(LinearMap {
            name: name.to_string(),
            what: "the control points",
            input,
            output,
            width,
            map,
        })
    }

    /// Names the input in shape errors (default "the control points").
    pub fn input_named(mut self, what: &'static str) -> Self {
        self.what = what;
        self
    }

    /// The map.
    pub fn map(&self) -> &dyn LinearKernel {
        &*self.map
    }

    /// `y_b = B x_b` (or `Bᵀ`) for every batch entry `b`, in parallel over the batch.
    fn apply_batched(&self, x: &[f64], y: &mut [f64], transpose: bool) {
        let (nx, ny) = if transpose {
            (self.output.numel(), self.input.numel())
        } else {
            (self.input.numel(), self.output.numel())
        };
        let run = |xb: &[f64], yb: &mut [f64]| {
            if transpose {
                self.map.apply_transpose(xb, self.width, yb);
            } else {
                self.map.apply(xb, self.width, yb);
            }
        };
        if y.len() == ny || nx == 0 || ny == 0 {
            if y.len() == ny {
                run(x, y);
            }
            return;
        }
        use rayon::prelude::*;
        y.par_chunks_mut(ny)
            .zip(x.par_chunks(nx))
            .for_each(|(yb, xb)| run(xb, yb));
    }
}

impl Operator for LinearMap {
    fn name(&self) -> &str {
        &self.name
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        eel_runtime::operator::expect_arity(&self.name, inputs, 1)?;
        let dims = inputs[0].dims();
        let own = self.input.dims();
        if dims.len() < own.len() || dims[dims.len() - own.len()..] != *own {
            return Err(OpError::shape(
                &self.name,
                inputs,
                format!(
                    "{} must have shape {} (or [..., {}] for a batch)",
                    self.what,
                    self.input,
                    own.iter()
                        .map(|d| d.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        let mut out = dims[..dims.len() - own.len()].to_vec();
        out.extend_from_slice(self.output.dims());
        Ok(vec![Shape::new(&out)])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        self.apply_batched(inputs[0].data(), outputs[0].data_mut(), false);
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cotangents: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        if !wanted[0] {
            return Ok(InputCotangents::from_iter([None]));
        }
        let mut g = args.uninit(args.input_shape(0));
        self.apply_batched(cotangents[0].data(), g.data_mut(), true);
        Ok(InputCotangents::from_iter([Some(g)]))
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tangents: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        Ok(match tangents[0] {
            Some(t) => {
                let mut y = args.uninit(args.output_shape(0));
                self.apply_batched(t.data(), y.data_mut(), false);
                OutputTangents::from_iter([y])
            }
            None => OutputTangents::from_iter([args.zeros(args.output_shape(0))]),
        })
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

/// A constant tensor, such as the control points of a volume read from a file: no inputs,
/// or one input of a given shape that the value does not depend on (a mesh operator asked
/// for its parametric coordinates).
#[derive(Clone)]
pub struct Constant {
    name: String,
    value: Arc<Tensor>,
    ignored: Option<Shape>,
}

impl fmt::Debug for Constant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Constant")
            .field("name", &self.name)
            .field("shape", self.value.shape())
            .finish()
    }
}

impl Constant {
    /// The operator `name` returning `value`.
    pub fn new(name: &str, value: Tensor) -> Self {
        Constant {
            name: name.to_string(),
            value: Arc::new(value),
            ignored: None,
        }
    }

    /// The operator `name` with one input of shape `input` that it ignores.
    pub fn ignoring(name: &str, value: Tensor, input: Shape) -> Self {
        Constant {
            name: name.to_string(),
            value: Arc::new(value),
            ignored: Some(input),
        }
    }
}

impl Operator for Constant {
    fn name(&self) -> &str {
        &self.name
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        match &self.ignored {
            None => eel_runtime::operator::expect_arity(&self.name, inputs, 0)?,
            Some(s) => {
                eel_runtime::operator::expect_arity(&self.name, inputs, 1)?;
                if inputs[0] != s {
                    return Err(OpError::shape(
                        &self.name,
                        inputs,
                        format!("the control points must have shape {s}"),
                    ));
                }
            }
        }
        Ok(vec![self.value.shape().clone()])
    }

    fn forward(
        &self,
        _inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        outputs[0].data_mut().copy_from_slice(self.value.data());
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        _args: &DerivArgs<'_>,
        _cotangents: &mut [Tensor],
        _wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        Ok(self.ignored.iter().map(|_| None).collect())
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        _tangents: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        Ok(OutputTangents::from_iter([args.zeros(self.value.shape())]))
    }

    fn has_jvp(&self) -> bool {
        true
    }
}
