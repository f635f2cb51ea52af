//! Tensor constructors with no inputs: zeros, ones, full(value), eye(n), and
//! linspace(start, stop, num) with x_i = start + i (stop - start)/(num - 1). They have no
//! inputs, so no derivatives flow into them; the compiler folds them into constants.

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::registry::{Arity, Attr, AttrKind, AttrSpec, AttrUnit, Attrs, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// What to fill.
#[derive(Clone, Debug, PartialEq)]
pub enum Fill {
    /// Every element `value`.
    Full {
        /// Registry name: "zeros", "ones" or "full".
        name: &'static str,
        /// Shape.
        shape: Shape,
        /// Value.
        value: f64,
    },
    /// The n x n identity.
    Eye(usize),
    /// `num` evenly spaced points from `start` to `stop` inclusive.
    Linspace {
        /// First point.
        start: f64,
        /// Last point.
        stop: f64,
        /// Number of points.
        num: usize,
    },
}

impl Operator for Fill {
    fn name(&self) -> &str {
        match self {
            Fill::Full { name, .. } => name,
            Fill::Eye(_) => "eye",
            Fill::Linspace { .. } => "linspace",
        }
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(self.name(), inputs, 0)?;
        Ok(vec![match self {
            Fill::Full { shape, .. } => shape.clone(),
            Fill::Eye(n) => Shape::new(&[*n, *n]),
            Fill::Linspace { num, .. } => Shape::new(&[*num]),
        }])
    }

    fn forward(
        &self,
        _inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        let y = outputs[0].data_mut();
        match self {
            Fill::Full { value, .. } => y.fill(*value),
            Fill::Eye(n) => {
                y.fill(0.0);
                for i in 0..*n {
                    y[i * n + i] = 1.0;
                }
            }
            Fill::Linspace { start, stop, num } => {
                let d = if *num > 1 {
                    (stop - start) / (*num - 1) as f64
                } else {
                    0.0
                };
                for (i, v) in y.iter_mut().enumerate() {
                    *v = start + d * i as f64;
                }
                if *num > 1 {
                    y[num - 1] = *stop;
                }
            }
        }
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        Uses::NONE
    }

    fn vjp(
        &self,
        _args: &DerivArgs<'_>,
        _cot: &mut [Tensor],
        _wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        Ok(smallvec![])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        _tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        Ok(smallvec![Tensor::zeros(args.output_shape(0).clone())])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

fn shape_attr(op: &str, a: &Attrs) -> Result<Shape, OpError> {
    let dims = a.ints(op, "shape")?;
    let mut out = Vec::with_capacity(dims.len());
    for d in dims {
        if d < 0 {
            return Err(OpError::invalid(op, format!("dimension {d} is negative")));
        }
        out.push(d as usize);
    }
    Ok(Shape::from(out))
}

fn count(op: &str, a: &Attrs, name: &str) -> Result<usize, OpError> {
    let n = a.int(op, name)?;
    usize::try_from(n)
        .map_err(|_| OpError::invalid(op, format!("`{name}` must be non-negative, got {n}")))
}

pub(crate) fn register(r: &mut Registry) {
    let shape = || AttrSpec::required("shape", AttrKind::Ints);
    let reg = |r: &mut Registry, info| r.register(info).expect("unique");
    reg(
        r,
        OpInfo::new(
            "zeros",
            "a tensor of zeros",
            Arity::Fixed(vec![]),
            vec![shape()],
            |a| {
                Ok(Arc::new(Fill::Full {
                    name: "zeros",
                    shape: shape_attr("zeros", a)?,
                    value: 0.0,
                }) as Arc<dyn Operator>)
            },
        ),
    );
    reg(
        r,
        OpInfo::new(
            "ones",
            "a tensor of ones",
            Arity::Fixed(vec![]),
            vec![shape()],
            |a| {
                Ok(Arc::new(Fill::Full {
                    name: "ones",
                    shape: shape_attr("ones", a)?,
                    value: 1.0,
                }) as Arc<dyn Operator>)
            },
        ),
    );
    reg(
        r,
        OpInfo::new(
            "full",
            "a tensor filled with one value",
            Arity::Fixed(vec![]),
            vec![
                shape(),
                AttrSpec::required("value", AttrKind::Float).with_unit(AttrUnit::Output),
            ],
            |a| {
                Ok(Arc::new(Fill::Full {
                    name: "full",
                    shape: shape_attr("full", a)?,
                    value: a.float("full", "value")?,
                }) as Arc<dyn Operator>)
            },
        ),
    );
    reg(
        r,
        OpInfo::new(
            "eye",
            "the n x n identity matrix",
            Arity::Fixed(vec![]),
            vec![AttrSpec::required("n", AttrKind::Int)],
            |a| Ok(Arc::new(Fill::Eye(count("eye", a, "n")?)) as Arc<dyn Operator>),
        ),
    );
    reg(
        r,
        OpInfo::new(
            "linspace",
            "num evenly spaced points from start to stop inclusive",
            Arity::Fixed(vec![]),
            vec![
                AttrSpec::required("start", AttrKind::Float).with_unit(AttrUnit::Output),
                AttrSpec::required("stop", AttrKind::Float).with_unit(AttrUnit::Output),
                AttrSpec::optional("num", AttrKind::Int, Attr::Int(50)),
            ],
            |a| {
                Ok(Arc::new(Fill::Linspace {
                    start: a.float("linspace", "start")?,
                    stop: a.float("linspace", "stop")?,
                    num: count("linspace", a, "num")?,
                }) as Arc<dyn Operator>)
            },
        ),
    );
}

impl Graph {
    /// A tensor of zeros.
    pub fn zeros(&mut self, shape: impl Into<Shape>) -> Result<Value, GraphError> {
        self.apply1(
            Arc::new(Fill::Full {
                name: "zeros",
                shape: shape.into(),
                value: 0.0,
            }),
            &[],
        )
    }

    /// A tensor of ones.
    pub fn ones(&mut self, shape: impl Into<Shape>) -> Result<Value, GraphError> {
        self.apply1(
            Arc::new(Fill::Full {
                name: "ones",
                shape: shape.into(),
                value: 1.0,
            }),
            &[],
        )
    }

    /// A tensor filled with `value`.
    pub fn full(&mut self, shape: impl Into<Shape>, value: f64) -> Result<Value, GraphError> {
        self.apply1(
            Arc::new(Fill::Full {
                name: "full",
                shape: shape.into(),
                value,
            }),
            &[],
        )
    }

    /// The n x n identity.
    pub fn eye(&mut self, n: usize) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Fill::Eye(n)), &[])
    }

    /// `num` evenly spaced points from `start` to `stop` inclusive.
    pub fn linspace(&mut self, start: f64, stop: f64, num: usize) -> Result<Value, GraphError> {
        self.apply1(Arc::new(Fill::Linspace { start, stop, num }), &[])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fills_fold_into_constants_with_the_right_values() {
        let mut g = Graph::new();
        let x = g.input("x", [3]).unwrap();
        let l = g.linspace(0.0, 1.0, 3).unwrap();
        let y = g.mul(x, l).unwrap();
        let e = g.eye(3).unwrap();
        let z = g.matmul(e, y).unwrap();
        g.output("z", z).unwrap();
        let prog = g.compile().unwrap();
        assert_eq!(prog.stats().folded, 2);
        assert_eq!(prog.instruction_names(), vec!["mul", "matmul"]);
        let out = prog
            .evaluator()
            .eval(&[Tensor::vector(&[2.0, 2.0, 2.0])])
            .unwrap();
        assert_eq!(out[0].data(), &[0.0, 1.0, 2.0]);
    }

    #[test]
    fn registry_constructors_validate() {
        let r = Registry::with_primitives();
        let e = r
            .build("eye", &Attrs::new().with("n", Attr::Int(-1)))
            .unwrap_err();
        assert_eq!(e.to_string(), "eye: `n` must be non-negative, got -1");
        let e = r.build("zeros", &Attrs::new()).unwrap_err();
        assert!(
            e.to_string().contains("missing required attribute `shape`"),
            "{e}"
        );
        assert!(
            r.build("ones", &Attrs::new().with("shape", Attr::Ints(vec![2, 2])))
                .is_ok()
        );
    }
}
