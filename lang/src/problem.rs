//! A compiled model as a nonlinear program for the optimizers: the design variables
//! flattened into one vector, and objective, variables and constraints scaled by the
//! model's `scale` factors (the optimizer works on `x_s = scale · x`, `f_s = ±scale · f`
//! with the sign for maximization, `c_s = scale · c`). One model evaluation (values and
//! the full Jacobian, reverse or forward mode, whichever is cheaper) per point.

use crate::model::Model;
use eel_runtime::optim::{Nlp, Point};
use eel_runtime::{Evaluator, Mode, Tensor};

/// The adapter.
pub struct ModelNlp<'m> {
    model: &'m Model,
    ev: Evaluator,
    /// Per flattened variable: its design scale.
    xscale: Vec<f64>,
    fscale: f64,
    /// Per flattened constraint element: (constraint index, scale).
    cscale: Vec<f64>,
    cl: Vec<f64>,
    cu: Vec<f64>,
    /// Evaluations so far.
    pub evaluations: usize,
}

impl<'m> ModelNlp<'m> {
    /// The program for `model`; it must have an objective.
    pub fn new(model: &'m Model) -> Self {
        let mut xscale = Vec::new();
        for d in &model.designs {
            xscale.extend(std::iter::repeat_n(d.scale, d.shape.numel()));
        }
        let fscale = model
            .objective
            .as_ref()
            .map_or(1.0, |o| if o.maximize { -o.scale } else { o.scale });
        let mut cscale = Vec::new();
        let (mut cl, mut cu) = (Vec::new(), Vec::new());
        let shapes: Vec<usize> = model.program.outputs().map(|(_, s)| s.numel()).collect();
        for c in &model.constraints {
            for _ in 0..shapes[c.output] {
                cscale.push(c.scale);
                cl.push(c.lower.map_or(f64::NEG_INFINITY, |v| v * c.scale));
                cu.push(c.upper.map_or(f64::INFINITY, |v| v * c.scale));
            }
        }
        ModelNlp {
            model,
            ev: model.program.evaluator(),
            xscale,
            fscale,
            cscale,
            cl,
            cu,
            evaluations: 0,
        }
    }

    /// The scaled starting point.
    pub fn start(&self) -> Vec<f64> {
        self.flatten(&self.model.initial_design())
    }

    /// Scaled flat vector of a design point.
    pub fn flatten(&self, design: &[Tensor]) -> Vec<f64> {
        design
            .iter()
            .flat_map(|t| t.data().iter().copied())
            .zip(&self.xscale)
            .map(|(v, s)| v * s)
            .collect()
    }

    /// The design tensors (SI) of a scaled flat vector.
    pub fn unflatten(&self, x: &[f64]) -> Vec<Tensor> {
        let mut k = 0;
        self.model
            .designs
            .iter()
            .map(|d| {
                let n = d.shape.numel();
                let data = (0..n).map(|i| x[k + i] / self.xscale[k + i]).collect();
                k += n;
                Tensor::new(d.shape.clone(), data).expect("sizes agree")
            })
            .collect()
    }
}

impl Nlp for ModelNlp<'_> {
    fn n(&self) -> usize {
        self.xscale.len()
    }

    fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        let mut lb = Vec::new();
        let mut ub = Vec::new();
        for d in &self.model.designs {
            let n = d.shape.numel();
            match &d.lower {
                Some(t) => lb.extend(t.data().iter().map(|v| v * d.scale)),
                None => lb.extend(std::iter::repeat_n(f64::NEG_INFINITY, n)),
            }
            match &d.upper {
                Some(t) => ub.extend(t.data().iter().map(|v| v * d.scale)),
                None => ub.extend(std::iter::repeat_n(f64::INFINITY, n)),
            }
        }
        (lb, ub)
    }

    fn constraint_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        (self.cl.clone(), self.cu.clone())
    }

    fn evaluate(&mut self, x: &[f64]) -> Result<Point, String> {
        self.evaluations += 1;
        let design = self.unflatten(x);
        let g = self
            .model
            .gradients(&mut self.ev, &design, Mode::Auto)
            .map_err(|e| e.to_string())?;
        let n = x.len();
        let f = g.values.objective.ok_or("the model has no objective")? * self.fscale;
        let grad: Vec<f64> = g
            .objective
            .ok_or("the model has no objective")?
            .iter()
            .flat_map(|t| t.data().to_vec())
            .zip(&self.xscale)
            .map(|(v, s)| v * self.fscale / s)
            .collect();
        let mut c = Vec::new();
        for t in &g.values.constraints {
            c.extend_from_slice(t.data());
        }
        for (v, s) in c.iter_mut().zip(&self.cscale) {
            *v *= s;
        }
        let m = c.len();
        let mut jac = vec![0.0; m * n];
        let mut row = 0;
        for (rows, value) in g.constraints.iter().zip(&g.values.constraints) {
            // rows[i] has shape g ++ design_i; g has `mg` elements.
            let mg = value.numel();
            let mut col = 0;
            for (i, block) in rows.iter().enumerate() {
                let nd = self.model.designs[i].shape.numel();
                for r in 0..mg {
                    for j in 0..nd {
                        jac[(row + r) * n + col + j] =
                            block.data()[r * nd + j] * self.cscale[row + r] / self.xscale[col + j];
                    }
                }
                col += nd;
            }
            row += mg;
        }
        Ok(Point { f, grad, c, jac })
    }
}
