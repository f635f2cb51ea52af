//! The graph builder: inputs, constants, operator nodes and named outputs. Shapes are
//! inferred and checked as each node is added, so a bad model fails at the node that is
//! wrong, with the operator and the shapes in the error.
//!
//! Nodes only refer to earlier values, so insertion order is a topological order.

use crate::error::{GraphError, Location};
use crate::operator::Operator;
use crate::program::Program;
use crate::registry::{Attrs, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use std::sync::Arc;

/// A tensor value in a [`Graph`] (one output of one node).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Value(pub(crate) u32);

impl Value {
    /// The value's index in its graph.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

#[derive(Clone, Debug)]
pub(crate) enum NodeKind {
    Input,
    Constant(Arc<Tensor>),
    Op {
        op: Arc<dyn Operator>,
        inputs: Vec<Value>,
    },
}

#[derive(Clone, Debug)]
pub(crate) struct Node {
    pub(crate) kind: NodeKind,
    pub(crate) outputs: Vec<Value>,
    pub(crate) location: Location,
}

#[derive(Clone, Debug)]
pub(crate) struct ValueInfo {
    pub(crate) node: u32,
    pub(crate) shape: Shape,
}

/// A dataflow graph of tensor operations, built once and compiled into a [`Program`].
#[derive(Clone, Debug, Default)]
pub struct Graph {
    pub(crate) nodes: Vec<Node>,
    pub(crate) values: Vec<ValueInfo>,
    pub(crate) inputs: Vec<(String, Value)>,
    pub(crate) outputs: Vec<(String, Value)>,
    location: Location,
}

impl Graph {
    /// An empty graph.
    pub fn new() -> Self {
        Graph::default()
    }

    /// Sets the source label attached to nodes added from now on (the language puts
    /// `file:line:column` here; NaN traces and runtime errors report it).
    pub fn set_location(&mut self, label: Option<String>) {
        self.location = Location(label);
    }

    fn push(&mut self, kind: NodeKind, shapes: Vec<Shape>) -> Vec<Value> {
        let node = self.nodes.len() as u32;
        let outputs: Vec<Value> = shapes
            .into_iter()
            .map(|shape| {
                self.values.push(ValueInfo { node, shape });
                Value(self.values.len() as u32 - 1)
            })
            .collect();
        self.nodes.push(Node {
            kind,
            outputs: outputs.clone(),
            location: self.location.clone(),
        });
        outputs
    }

    /// Declares an input of the program (inputs are positional in declaration order).
    pub fn input(&mut self, name: &str, shape: impl Into<Shape>) -> Result<Value, GraphError> {
        let shape = shape.into();
        self.check_size(name, &shape)?;
        if self.inputs.iter().any(|(n, _)| n == name) {
            return Err(GraphError::DuplicateName {
                kind: "input",
                name: name.to_string(),
            });
        }
        let v = self.push(NodeKind::Input, vec![shape])[0];
        self.inputs.push((name.to_string(), v));
        Ok(v)
    }

    /// A constant tensor.
    pub fn constant(&mut self, t: Tensor) -> Value {
        let shape = t.shape().clone();
        self.push(NodeKind::Constant(Arc::new(t)), vec![shape])[0]
    }

    /// A scalar constant.
    pub fn scalar(&mut self, v: f64) -> Value {
        self.constant(Tensor::scalar(v))
    }

    /// Rejects shapes whose element count overflows.
    fn check_size(&self, what: &str, s: &Shape) -> Result<(), GraphError> {
        match s.checked_numel() {
            Some(_) => Ok(()),
            None => Err(GraphError::Op {
                source: crate::error::OpError::invalid(
                    what,
                    format!("shape {s} has more elements than memory can address"),
                ),
                location: self.location.clone(),
            }),
        }
    }

    fn check(&self, v: Value) -> Result<&Shape, GraphError> {
        self.values
            .get(v.index())
            .map(|i| &i.shape)
            .ok_or(GraphError::UnknownValue(v.index()))
    }

    /// The shape of a value.
    pub fn shape(&self, v: Value) -> Result<&Shape, GraphError> {
        self.check(v)
    }

    /// Adds a node applying `op` to `inputs`; returns its outputs.
    pub fn apply(
        &mut self,
        op: Arc<dyn Operator>,
        inputs: &[Value],
    ) -> Result<Vec<Value>, GraphError> {
        let mut shapes = Vec::with_capacity(inputs.len());
        for &v in inputs {
            shapes.push(self.check(v)?);
        }
        let out = op.output_shapes(&shapes).map_err(|source| GraphError::Op {
            source,
            location: self.location.clone(),
        })?;
        for s in &out {
            self.check_size(op.name(), s)?;
        }
        Ok(self.push(
            NodeKind::Op {
                op,
                inputs: inputs.to_vec(),
            },
            out,
        ))
    }

    /// Adds a single-output node.
    pub fn apply1(&mut self, op: Arc<dyn Operator>, inputs: &[Value]) -> Result<Value, GraphError> {
        let name = op.name().to_string();
        let out = self.apply(op, inputs)?;
        match out.as_slice() {
            [v] => Ok(*v),
            _ => Err(GraphError::Op {
                source: crate::error::OpError::invalid(
                    &name,
                    format!("has {} outputs where one was expected", out.len()),
                ),
                location: self.location.clone(),
            }),
        }
    }

    /// Adds a node for registry operator `name` configured with `attrs`.
    pub fn call(
        &mut self,
        registry: &Registry,
        name: &str,
        attrs: &Attrs,
        inputs: &[Value],
    ) -> Result<Vec<Value>, GraphError> {
        let op = registry
            .build(name, attrs)
            .map_err(|source| GraphError::Op {
                source,
                location: self.location.clone(),
            })?;
        self.apply(op, inputs)
    }

    /// Marks `v` as a named output of the program.
    pub fn output(&mut self, name: &str, v: Value) -> Result<(), GraphError> {
        self.check(v)?;
        if self.outputs.iter().any(|(n, _)| n == name) {
            return Err(GraphError::DuplicateName {
                kind: "output",
                name: name.to_string(),
            });
        }
        self.outputs.push((name.to_string(), v));
        Ok(())
    }

    /// A program computing `v` alone from this graph's inputs (the graph's outputs left
    /// out): for a value derived from inputs that must be evaluated on its own, such as a
    /// parameter whose value is an expression of other parameters.
    pub fn program_of(&self, v: Value) -> Result<Arc<Program>, GraphError> {
        let mut g = Graph {
            nodes: self.nodes.clone(),
            values: self.values.clone(),
            inputs: self.inputs.clone(),
            outputs: Vec::new(),
            location: Location::default(),
        };
        g.output("value", v)?;
        g.compile()
    }

    /// Number of nodes.
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Compiles into a program with the default optimizations.
    pub fn compile(&self) -> Result<Arc<Program>, GraphError> {
        Program::compile(self, &crate::program::CompileOptions::default())
    }

    /// Compiles with explicit options.
    pub fn compile_with(
        &self,
        opts: &crate::program::CompileOptions,
    ) -> Result<Arc<Program>, GraphError> {
        Program::compile(self, opts)
    }
}
