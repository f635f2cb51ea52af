//! The operator trait: shape inference, forward evaluation, reverse (vjp) and optional
//! forward (jvp) derivatives, and the minimal state a derivative needs.
//!
//! An operator is a pure function of its input tensors, configured at construction.
//! Fine-grained primitives (add, sin, matmul) and coarse operators (a whole linear solve,
//! later a panel solve or an implicit state with a sub-program inside) implement the same
//! trait. Everything an operator's derivative reads must be declared in [`Operator::uses`]
//! (inputs and outputs the program keeps alive) or returned from `forward` as saved state;
//! the program frees or reuses every other buffer.

use crate::error::OpError;
use crate::ops::fused::ScalarOp;
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::SmallVec;
use std::any::Any;
use std::cell::RefCell;
use std::fmt;

/// The input cotangents a `vjp` returns, one per input (`None`: zero or not wanted).
pub type InputCotangents = SmallVec<[Option<Tensor>; 2]>;

/// The output tangents a `jvp` returns, one per output.
pub type OutputTangents = SmallVec<[Tensor; 1]>;

/// State an operator keeps from `forward` for its derivatives (a factorization, say).
pub type Saved = Option<Box<dyn Any + Send + Sync>>;

/// Which inputs a derivative reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputUse {
    /// Every input.
    All,
    /// No input.
    None,
    /// Inputs whose bit is set (bit `i` is input `i`; inputs beyond 63 are never kept).
    Mask(u64),
}

/// What the derivatives of an operator read, besides the cotangents or tangents.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Uses {
    /// Inputs read by `vjp` / `jvp`.
    pub inputs: InputUse,
    /// Whether `vjp` / `jvp` read the operator's own outputs.
    pub outputs: bool,
}

impl Uses {
    /// For a product-like operator whose derivative for input 0 reads input 1 and for
    /// input 1 reads input 0: keeps just the partners of the wanted inputs.
    pub fn partners(wanted: &[bool]) -> Uses {
        let mut m = 0u64;
        if wanted.first() == Some(&true) {
            m |= 0b10;
        }
        if wanted.get(1) == Some(&true) {
            m |= 0b01;
        }
        Uses {
            inputs: InputUse::Mask(m),
            outputs: false,
        }
    }

    /// Reads every input and every output (the conservative default).
    pub const ALL: Uses = Uses {
        inputs: InputUse::All,
        outputs: true,
    };
    /// Reads nothing (linear operators).
    pub const NONE: Uses = Uses {
        inputs: InputUse::None,
        outputs: false,
    };
    /// Reads inputs only.
    pub const INPUTS: Uses = Uses {
        inputs: InputUse::All,
        outputs: false,
    };
    /// Reads outputs only.
    pub const OUTPUTS: Uses = Uses {
        inputs: InputUse::None,
        outputs: true,
    };

    /// Whether input `i` is read.
    pub fn input(&self, i: usize) -> bool {
        match self.inputs {
            InputUse::All => true,
            InputUse::None => false,
            InputUse::Mask(m) => i < 64 && (m >> i) & 1 == 1,
        }
    }
}

/// What a derivative of one node can see: the retained inputs and outputs (by
/// [`Operator::uses`]), every shape, and the saved state.
pub struct DerivArgs<'a> {
    pub(crate) op: &'a str,
    pub(crate) source: Source<'a>,
    pub(crate) saved: Option<&'a (dyn Any + Send + Sync)>,
    pub(crate) pool: Option<&'a RefCell<Pool>>,
    pub(crate) last_sweep: bool,
}

/// Where a [`DerivArgs`] finds values: explicit slices, or (inside an evaluator) a
/// [`ValueLookup`] over the evaluator's buffers, asked only when the operator wants a
/// value. The operator contract knows nothing of how an evaluator stores them.
pub(crate) enum Source<'a> {
    Slices {
        inputs: &'a [Option<&'a Tensor>],
        input_shapes: &'a [&'a Shape],
        outputs: &'a [Option<&'a Tensor>],
        output_shapes: &'a [&'a Shape],
    },
    Lookup {
        values: &'a dyn ValueLookup,
        inputs: &'a [u32],
        outputs: &'a [u32],
    },
}

/// Values by id, as an evaluator keeps them (implemented by the evaluator: the operator
/// contract depends on this trait, not on the program's layout).
pub(crate) trait ValueLookup {
    /// The value `v` if it is kept (a constant, or a retained buffer).
    fn value(&self, v: u32) -> Option<&Tensor>;
    /// The shape of value `v`.
    fn shape(&self, v: u32) -> &Shape;
}

impl<'a> Source<'a> {
    fn value(&self, outputs: bool, i: usize) -> Option<&'a Tensor> {
        match *self {
            Source::Slices {
                inputs, outputs: o, ..
            } => (if outputs { o } else { inputs }).get(i).copied().flatten(),
            Source::Lookup {
                values,
                inputs,
                outputs: o,
            } => values.value(*(if outputs { o } else { inputs }).get(i)?),
        }
    }

    fn shape(&self, outputs: bool, i: usize) -> &'a Shape {
        match *self {
            Source::Slices {
                input_shapes,
                output_shapes,
                ..
            } => (if outputs { output_shapes } else { input_shapes })[i],
            Source::Lookup {
                values,
                inputs,
                outputs: o,
            } => values.shape((if outputs { o } else { inputs })[i]),
        }
    }

    fn n_inputs(&self) -> usize {
        match *self {
            Source::Slices { input_shapes, .. } => input_shapes.len(),
            Source::Lookup { inputs, .. } => inputs.len(),
        }
    }
}

/// Spare buffers recycled between derivative sweeps, by element count, so that sweeps
/// over large tensors do not keep asking the system allocator for fresh pages.
#[derive(Debug, Default)]
pub struct Pool {
    /// (element count, spare buffers); few distinct sizes occur, so a linear scan is
    /// the cheapest lookup.
    free: Vec<(usize, Vec<Vec<f64>>)>,
}

impl Pool {
    /// At most this many spare buffers are kept per size.
    const PER_SIZE: usize = 16;

    /// A buffer of `n` elements with unspecified contents.
    pub fn take(&mut self, n: usize) -> Vec<f64> {
        match self
            .free
            .iter_mut()
            .find(|(k, _)| *k == n)
            .and_then(|(_, l)| l.pop())
        {
            Some(v) => v,
            None => vec![0.0; n],
        }
    }

    /// Returns a buffer for reuse.
    pub fn give(&mut self, v: Vec<f64>) {
        let n = v.len();
        if n == 0 {
            return;
        }
        match self.free.iter_mut().find(|(k, _)| *k == n) {
            Some((_, l)) if l.len() < Self::PER_SIZE => l.push(v),
            Some(_) => {}
            None => self.free.push((n, vec![v])),
        }
    }
}

impl<'a> DerivArgs<'a> {
    /// Builds the arguments by hand (for calling an operator's derivative directly).
    pub fn new(
        op: &'a str,
        inputs: &'a [Option<&'a Tensor>],
        input_shapes: &'a [&'a Shape],
        outputs: &'a [Option<&'a Tensor>],
        output_shapes: &'a [&'a Shape],
        saved: Option<&'a (dyn Any + Send + Sync)>,
    ) -> Self {
        DerivArgs {
            op,
            source: Source::Slices {
                inputs,
                input_shapes,
                outputs,
                output_shapes,
            },
            saved,
            pool: None,
            last_sweep: false,
        }
    }

    /// Whether this reverse sweep is the last that reads this linearization's saved
    /// state (the evaluator asks for no other derivative before linearizing again): an
    /// operator may then move buffers out of its saved state instead of copying them
    /// (through interior mutability, as the saved state is shared). False for a sweep
    /// asked for through [`crate::Evaluator::vjp`], which may be followed by others.
    pub fn last_sweep(&self) -> bool {
        self.last_sweep
    }

    /// A zero tensor of `shape` for a derivative result (recycled storage when the
    /// evaluator has spare buffers).
    pub fn zeros(&self, shape: &Shape) -> Tensor {
        let mut t = self.uninit(shape);
        t.data_mut().fill(0.0);
        t
    }

    /// A copy of `t` in recycled storage.
    pub fn copy(&self, t: &Tensor) -> Tensor {
        let mut c = self.uninit(t.shape());
        c.data_mut().copy_from_slice(t.data());
        c
    }

    /// A tensor of `shape` whose contents the caller overwrites entirely.
    pub fn uninit(&self, shape: &Shape) -> Tensor {
        let n = shape.numel();
        let data = match self.pool {
            Some(p) => p.borrow_mut().take(n),
            None => vec![0.0; n],
        };
        Tensor::from_parts(shape.clone(), data)
    }

    /// Hands a tensor that is no longer needed back for reuse.
    pub fn recycle(&self, t: Tensor) {
        if let Some(p) = self.pool {
            p.borrow_mut().give(t.into_data());
        }
    }

    /// Input `i`, if it was retained.
    pub fn input(&self, i: usize) -> Result<&'a Tensor, OpError> {
        self.source
            .value(false, i)
            .ok_or_else(|| OpError::NotRetained {
                op: self.op.to_string(),
                what: format!("input {i}"),
            })
    }

    /// Output `i`, if it was retained.
    pub fn output(&self, i: usize) -> Result<&'a Tensor, OpError> {
        self.source
            .value(true, i)
            .ok_or_else(|| OpError::NotRetained {
                op: self.op.to_string(),
                what: format!("output {i}"),
            })
    }

    /// The shape of input `i` (always available).
    pub fn input_shape(&self, i: usize) -> &'a Shape {
        self.source.shape(false, i)
    }

    /// The shape of output `i` (always available).
    pub fn output_shape(&self, i: usize) -> &'a Shape {
        self.source.shape(true, i)
    }

    /// Number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.source.n_inputs()
    }

    /// The state saved by `forward`, downcast to `T`.
    pub fn saved<T: 'static>(&self) -> Result<&'a T, OpError> {
        self.saved
            .and_then(|s| s.downcast_ref::<T>())
            .ok_or_else(|| OpError::NotRetained {
                op: self.op.to_string(),
                what: "saved state".to_string(),
            })
    }
}

/// A differentiable operation on tensors.
pub trait Operator: Send + Sync + fmt::Debug {
    /// The registry name (`"add"`, `"matmul"`).
    fn name(&self) -> &str;

    /// The output shapes for these input shapes, or a shape error. Called once, when the
    /// node is added to a graph.
    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError>;

    /// Computes the outputs into `outputs`, which arrive with their shapes set and
    /// arbitrary contents. With `save`, returns what the derivatives need beyond
    /// [`Operator::uses`].
    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError>;

    /// The forward pass of a linearization: computes the outputs as [`Operator::forward`]
    /// with `save` does and returns the saved state, knowing which inputs carry
    /// derivatives (`varies`, as [`Operator::uses`] was told). An operator may
    /// precompute its derivatives here (a fused kernel whose outputs are full sums
    /// computes their gradients in the same pass as their values). Default:
    /// `forward(inputs, outputs, true)`.
    fn forward_linearize(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        varies: &[bool],
    ) -> Result<Saved, OpError> {
        let _ = varies;
        self.forward(inputs, outputs, true)
    }

    /// Which inputs and outputs `vjp` and `jvp` read when the inputs flagged in `wanted`
    /// carry derivatives (the others are constant with respect to the request: no
    /// cotangent is wanted for them and their tangent is zero). The program keeps exactly
    /// these alive for the derivative sweeps; for `a * b` with only `a` varying, that is
    /// `b` alone.
    fn uses(&self, wanted: &[bool]) -> Uses {
        let _ = wanted;
        Uses::ALL
    }

    /// Reverse mode: given the cotangents of every output, the cotangents of the inputs
    /// whose `wanted` flag is set (`None` means zero or not wanted). Returned tensors have
    /// the input shapes. The cotangents belong to the operator: it may overwrite them or
    /// take them (`std::mem::take`) to return as an input cotangent without a copy.
    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cotangents: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError>;

    /// Forward mode: given input tangents (`None` is zero), the tangent of every output.
    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tangents: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let _ = (args, tangents);
        Err(OpError::NoDerivative {
            op: self.name().to_string(),
            mode: "forward",
        })
    }

    /// Whether [`Operator::jvp`] is implemented (automatic mode selection avoids forward
    /// mode through operators without it).
    fn has_jvp(&self) -> bool {
        false
    }

    /// A key identifying this operator with its configuration: two nodes with equal keys
    /// and equal inputs are merged. `None` (the default) disables merging.
    fn cse_key(&self) -> Option<String> {
        None
    }

    /// The scalar function this operator applies elementwise (or [`ScalarOp::Sum`] for a
    /// sum over axes), if it is one: the compiler may then fuse it with its neighbours
    /// into one kernel (`crate::ops::fused`). The kernel evaluates the function with the
    /// formulas of the primitive of the same name, so only the runtime's own elementwise
    /// primitives declare it.
    fn fusable(&self) -> Option<ScalarOp> {
        None
    }

    /// When the output (of a one-input operator) is the input's elements
    /// `offset .. offset + numel(output)` in their order — a reshape, or a slice of
    /// contiguous memory — that `offset`. A fused kernel then reads the input in place
    /// and the operator's own instruction disappears when nothing else reads its result
    /// (`crate::fuse`). Derivatives follow: the view's cotangent is the input's over the
    /// same range, zero elsewhere.
    fn flat_view(&self, _input: &Shape) -> Option<usize> {
        None
    }

    /// Whether a node whose inputs are all constants may be evaluated at compile time.
    fn foldable(&self) -> bool {
        true
    }
}

/// Checks the number of inputs.
pub fn expect_arity(op: &str, inputs: &[&Shape], n: usize) -> Result<(), OpError> {
    if inputs.len() == n {
        Ok(())
    } else {
        Err(OpError::arity(op, n.to_string(), inputs.len()))
    }
}
