//! Evaluation of a compiled [`Program`] and its total derivatives.
//!
//! An [`Evaluator`] owns the buffers of one program and reuses them across evaluations.
//! [`Evaluator::eval`] computes outputs only. [`Evaluator::linearize`] evaluates while
//! keeping what the derivative sweeps need for a chosen set of inputs (`wrt`) and outputs
//! (`of`); after it, [`Evaluator::vjp`] (reverse mode, one sweep per cotangent) and
//! [`Evaluator::jvp`] (forward mode, one sweep per tangent) run over the *active*
//! instructions only: those that depend on a `wrt` input and that an `of` output depends
//! on. [`Evaluator::jacobian`] assembles full Jacobians in the cheaper mode.

use crate::error::{EvalError, Location, OpError};
use crate::operator::{DerivArgs, Pool, Saved, Source, ValueLookup};
use crate::program::{BufferPlan, Def, NO_BUFFER, Program};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::SmallVec;
use std::borrow::Borrow;
use std::cell::RefCell;
use std::sync::Arc;

thread_local! {
    /// Whether the evaluation running on this thread traces non-finite values, so that
    /// operators holding sub-programs (components, implicit solves, loops) trace inside
    /// them too.
    static TRACING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether the evaluation calling the current operator traces non-finite values (see
/// [`EvalOptions::trace_nonfinite`]); operators that evaluate sub-programs pass it on.
pub fn tracing() -> bool {
    TRACING.with(|t| t.get())
}

/// Restores the thread's tracing flag when an evaluation ends.
struct TraceGuard(bool);

impl Drop for TraceGuard {
    fn drop(&mut self) {
        TRACING.with(|t| t.set(self.0));
    }
}

/// Evaluation options.
#[derive(Clone, Debug, Default)]
pub struct EvalOptions {
    /// Check every input and every node's outputs (and derivative results) for NaN and
    /// infinity, stopping at the first node that produces one and reporting it.
    pub trace_nonfinite: bool,
}

/// How to assemble a Jacobian.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Mode {
    /// Reverse if there are no more output elements than input elements (or if an
    /// active operator lacks a forward derivative), forward otherwise.
    #[default]
    Auto,
    /// One forward (jvp) sweep per input element.
    Forward,
    /// One reverse (vjp) sweep per output element.
    Reverse,
}

/// A dense Jacobian of several outputs with respect to several inputs. Rows are the
/// concatenated (row-major) elements of the outputs, columns those of the inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct Jacobian {
    /// Number of rows (output elements).
    pub rows: usize,
    /// Number of columns (input elements).
    pub cols: usize,
    /// Row-major entries.
    pub data: Vec<f64>,
    /// The mode that computed it.
    pub mode: Mode,
    row_blocks: Vec<(usize, Shape)>,
    col_blocks: Vec<(usize, Shape)>,
}

impl Jacobian {
    /// Entry (r, c).
    pub fn get(&self, r: usize, c: usize) -> f64 {
        self.data[r * self.cols + c]
    }

    /// Every block, `blocks[o][i] = d output[o] / d input[i]` (see [`Jacobian::block`]);
    /// a Jacobian of one block hands over its storage.
    pub fn into_blocks(mut self) -> Vec<Vec<Tensor>> {
        if self.row_blocks.len() == 1 && self.col_blocks.len() == 1 {
            let mut dims = self.row_blocks[0].1.dims().to_vec();
            dims.extend_from_slice(self.col_blocks[0].1.dims());
            let data = std::mem::take(&mut self.data);
            return vec![vec![
                Tensor::new(dims, data).expect("block size is consistent"),
            ]];
        }
        (0..self.row_blocks.len())
            .map(|o| {
                (0..self.col_blocks.len())
                    .map(|i| self.block(o, i))
                    .collect()
            })
            .collect()
    }

    /// The block `d output[o] / d input[i]` with shape `out_shape ++ in_shape`.
    pub fn block(&self, o: usize, i: usize) -> Tensor {
        let (r0, rs) = &self.row_blocks[o];
        let (c0, cs) = &self.col_blocks[i];
        let (nr, nc) = (rs.numel(), cs.numel());
        let mut data = Vec::with_capacity(nr * nc);
        for r in 0..nr {
            let s = (r0 + r) * self.cols + c0;
            data.extend_from_slice(&self.data[s..s + nc]);
        }
        let mut dims = rs.dims().to_vec();
        dims.extend_from_slice(cs.dims());
        Tensor::new(dims, data).expect("block size is consistent")
    }
}

struct DerivPlan {
    wrt: Vec<usize>,
    of: Vec<usize>,
    active: Vec<bool>,
    active_list: Vec<u32>,
    varies: Vec<bool>,
    retained: Vec<bool>,
    buffers: BufferPlan,
    all_jvp: bool,
}

/// Evaluates one program many times, reusing its buffers; computes derivatives.
pub struct Evaluator {
    prog: Arc<Program>,
    /// Options for subsequent evaluations.
    pub options: EvalOptions,
    bufs: Vec<Tensor>,
    saved: Vec<Saved>,
    plans: Vec<DerivPlan>,
    linearized: Option<usize>,
    /// Per-value cotangent / tangent slots, kept between sweeps (all `None` between).
    slots: Vec<Option<Tensor>>,
    /// Spare derivative buffers, recycled between sweeps.
    pool: RefCell<Pool>,
}

impl std::fmt::Debug for Evaluator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Evaluator").finish_non_exhaustive()
    }
}

fn value_ref<'a, B: Borrow<Tensor>>(
    prog: &'a Program,
    bufs: &'a [Tensor],
    inputs: &'a [B],
    plan: &BufferPlan,
    v: u32,
) -> &'a Tensor {
    match prog.values[v as usize].def {
        Def::Const(c) => &prog.consts[c],
        Def::Input(pos) => inputs[pos].borrow(),
        Def::Instr(_) => &bufs[plan.buf_of[v as usize] as usize],
    }
}

/// The first non-finite element of `x` and its index.
pub(crate) fn first_nonfinite(x: &[f64]) -> Option<(usize, f64)> {
    x.iter()
        .enumerate()
        .find(|(_, x)| !x.is_finite())
        .map(|(i, &x)| (i, x))
}

fn op_err(source: OpError, location: &Location) -> EvalError {
    if let OpError::NonFinite {
        op,
        location,
        index,
        value,
    } = source
    {
        // A fused kernel names the step (and its source label) that produced it.
        return EvalError::NonFinite {
            op,
            location,
            output: 0,
            index,
            value,
        };
    }
    EvalError::Op {
        source,
        location: location.clone(),
    }
}

impl Evaluator {
    /// A new evaluator for `prog`.
    pub fn new(prog: Arc<Program>) -> Self {
        let n = prog.instrs.len();
        Evaluator {
            prog,
            options: EvalOptions::default(),
            bufs: Vec::new(),
            saved: (0..n).map(|_| None).collect(),
            plans: Vec::new(),
            linearized: None,
            slots: Vec::new(),
            pool: RefCell::new(Pool::default()),
        }
    }

    /// The program.
    pub fn program(&self) -> &Arc<Program> {
        &self.prog
    }

    fn run_forward<B: Borrow<Tensor>>(
        &mut self,
        inputs: &[B],
        plan: Option<usize>,
    ) -> Result<Vec<Tensor>, EvalError> {
        let mut out = Vec::new();
        self.run_forward_into(inputs, plan, &mut out)?;
        Ok(out)
    }

    /// Runs the program and writes its outputs into `out` (resized to the output count;
    /// tensors already there are reused as storage).
    fn run_forward_into<B: Borrow<Tensor>>(
        &mut self,
        inputs: &[B],
        plan: Option<usize>,
        out: &mut Vec<Tensor>,
    ) -> Result<(), EvalError> {
        let _guard =
            TraceGuard(TRACING.with(|t| t.replace(self.options.trace_nonfinite || tracing())));
        let prog = &*self.prog;
        if inputs.len() != prog.inputs.len() {
            return Err(EvalError::InputCount {
                expected: prog.inputs.len(),
                got: inputs.len(),
            });
        }
        let (bplan, active) = match plan {
            Some(p) => (&self.plans[p].buffers, Some(&self.plans[p].active)),
            None => (&prog.forward_plan, None),
        };
        if self.bufs.len() < bplan.n_buffers {
            self.bufs.resize_with(bplan.n_buffers, Tensor::default);
        }
        let trace = tracing();
        for ((name, v), t) in prog.inputs.iter().zip(inputs) {
            let t: &Tensor = t.borrow();
            let shape = &prog.values[*v as usize].shape;
            if t.shape() != shape {
                return Err(EvalError::InputShape {
                    name: name.clone(),
                    expected: shape.clone(),
                    got: t.shape().clone(),
                });
            }
            if trace && let Some((index, value)) = first_nonfinite(t.data()) {
                return Err(EvalError::NonFiniteInput {
                    name: name.clone(),
                    value,
                    index,
                });
            }
            // Inputs are read in place; a linearization copies the ones its derivatives
            // read (below), since they must outlive this call.
            if plan.is_some_and(|p| self.plans[p].retained[*v as usize]) {
                let b = &mut self.bufs[bplan.buf_of[*v as usize] as usize];
                b.reset(shape);
                b.data_mut().copy_from_slice(t.data());
            }
        }
        for (k, ins) in prog.instrs.iter().enumerate() {
            let mut outs: SmallVec<[Tensor; 2]> = SmallVec::new();
            for &o in &ins.outputs {
                let mut t = std::mem::take(&mut self.bufs[bplan.buf_of[o as usize] as usize]);
                t.try_reset(&prog.values[o as usize].shape).map_err(|e| {
                    op_err(
                        OpError::numerical(ins.op.name(), e.to_string()),
                        &ins.location,
                    )
                })?;
                outs.push(t);
            }
            let save = active.is_some_and(|a| a[k]);
            let result = {
                let args: SmallVec<[&Tensor; 4]> = small(
                    ins.inputs
                        .iter()
                        .map(|&v| value_ref(prog, &self.bufs, inputs, bplan, v)),
                );
                match plan {
                    Some(p) if save => {
                        let varies = &self.plans[p].varies;
                        let v: SmallVec<[bool; 4]> =
                            ins.inputs.iter().map(|&i| varies[i as usize]).collect();
                        ins.op.forward_linearize(&args, &mut outs, &v)
                    }
                    _ => ins.op.forward(&args, &mut outs, save),
                }
            };
            let saved = result.map_err(|e| op_err(e, &ins.location))?;
            if trace {
                for (j, t) in outs.iter().enumerate() {
                    if let Some((index, value)) = first_nonfinite(t.data()) {
                        return Err(EvalError::NonFinite {
                            op: ins.op.name().to_string(),
                            location: ins.location.clone(),
                            output: j,
                            index,
                            value,
                        });
                    }
                }
            }
            for (&o, t) in ins.outputs.iter().zip(outs) {
                self.bufs[bplan.buf_of[o as usize] as usize] = t;
            }
            if save {
                self.saved[k] = saved;
            }
        }
        out.truncate(prog.outputs.len());
        out.resize_with(prog.outputs.len(), Tensor::default);
        for (o, &(_, v)) in out.iter_mut().zip(&prog.outputs) {
            let src = value_ref(prog, &self.bufs, inputs, bplan, v);
            o.reset(src.shape());
            o.data_mut().copy_from_slice(src.data());
        }
        Ok(())
    }

    /// Evaluates the outputs for these inputs (positional, in declaration order).
    pub fn eval(&mut self, inputs: &[Tensor]) -> Result<Vec<Tensor>, EvalError> {
        self.linearized = None;
        self.run_forward(inputs, None)
    }

    /// [`Evaluator::eval`] on borrowed inputs: nothing is copied to call it (a model binds
    /// its parameters once and passes references).
    pub fn eval_refs(&mut self, inputs: &[&Tensor]) -> Result<Vec<Tensor>, EvalError> {
        self.linearized = None;
        self.run_forward(inputs, None)
    }

    /// [`Evaluator::eval`] writing the outputs into `out`, whose tensors are reused as
    /// storage (no allocation once their sizes fit): for loops that evaluate one small
    /// program many times.
    pub fn eval_into(&mut self, inputs: &[Tensor], out: &mut Vec<Tensor>) -> Result<(), EvalError> {
        self.linearized = None;
        self.run_forward_into(inputs, None, out)
    }

    /// [`Evaluator::linearize`] writing the outputs into `out` (see
    /// [`Evaluator::eval_into`]).
    /// `inputs`: owned tensors (`&[Tensor]`) or references (`&[&Tensor]`).
    pub fn linearize_into<B: Borrow<Tensor>>(
        &mut self,
        inputs: &[B],
        wrt: &[usize],
        of: &[usize],
        out: &mut Vec<Tensor>,
    ) -> Result<(), EvalError> {
        self.linearized = None;
        let p = self.plan_for(wrt, of)?;
        for s in &mut self.saved {
            *s = None;
        }
        self.run_forward_into(inputs, Some(p), out)?;
        self.linearized = Some(p);
        Ok(())
    }

    /// Gives tensors (such as cotangents returned by [`Evaluator::vjp`]) back to this
    /// evaluator's buffer pool, so that the next sweep reuses their storage.
    pub fn recycle(&self, ts: impl IntoIterator<Item = Tensor>) {
        let mut pool = self.pool.borrow_mut();
        for t in ts {
            pool.give(t.into_data());
        }
    }

    fn plan_for(&mut self, wrt: &[usize], of: &[usize]) -> Result<usize, EvalError> {
        if let Some(i) = self.plans.iter().position(|p| p.wrt == wrt && p.of == of) {
            return Ok(i);
        }
        let prog = &*self.prog;
        for &i in wrt {
            if i >= prog.inputs.len() {
                return Err(EvalError::Request(format!(
                    "input index {i} out of range (the program has {} inputs)",
                    prog.inputs.len()
                )));
            }
        }
        for &o in of {
            if o >= prog.outputs.len() {
                return Err(EvalError::Request(format!(
                    "output index {o} out of range (the program has {} outputs)",
                    prog.outputs.len()
                )));
            }
        }
        let nv = prog.values.len();
        let mut varies = vec![false; nv];
        for &i in wrt {
            varies[prog.inputs[i].1 as usize] = true;
        }
        for ins in &prog.instrs {
            if ins.inputs.iter().any(|&v| varies[v as usize]) {
                for &o in &ins.outputs {
                    varies[o as usize] = true;
                }
            }
        }
        let mut needed = vec![false; nv];
        for &o in of {
            needed[prog.outputs[o].1 as usize] = true;
        }
        let mut active = vec![false; prog.instrs.len()];
        for (k, ins) in prog.instrs.iter().enumerate().rev() {
            if ins.outputs.iter().any(|&o| needed[o as usize]) {
                for &v in &ins.inputs {
                    needed[v as usize] = true;
                }
                active[k] = ins.outputs.iter().any(|&o| varies[o as usize]);
            }
        }
        let mut retained = vec![false; nv];
        let mut all_jvp = true;
        for (k, ins) in prog.instrs.iter().enumerate() {
            if !active[k] {
                continue;
            }
            all_jvp &= ins.op.has_jvp();
            let wanted: SmallVec<[bool; 4]> =
                ins.inputs.iter().map(|&v| varies[v as usize]).collect();
            let uses = ins.op.uses(&wanted);
            for (j, &v) in ins.inputs.iter().enumerate() {
                if uses.input(j) {
                    retained[v as usize] = true;
                }
            }
            if uses.outputs {
                for &o in &ins.outputs {
                    retained[o as usize] = true;
                }
            }
        }
        let buffers = prog.plan_buffers(&retained);
        let active_list = (0..prog.instrs.len() as u32)
            .filter(|&k| active[k as usize])
            .collect();
        self.plans.push(DerivPlan {
            wrt: wrt.to_vec(),
            of: of.to_vec(),
            active,
            active_list,
            varies,
            retained,
            buffers,
            all_jvp,
        });
        Ok(self.plans.len() - 1)
    }

    /// Evaluates the outputs and keeps what derivatives of outputs `of` with respect to
    /// inputs `wrt` need. Afterwards [`Evaluator::vjp`] and [`Evaluator::jvp`] apply.
    /// `inputs`: owned tensors (`&[Tensor]`) or references (`&[&Tensor]`).
    pub fn linearize<B: Borrow<Tensor>>(
        &mut self,
        inputs: &[B],
        wrt: &[usize],
        of: &[usize],
    ) -> Result<Vec<Tensor>, EvalError> {
        let mut out = Vec::new();
        self.linearize_into(inputs, wrt, of, &mut out)?;
        Ok(out)
    }

    /// Buffers allocated by the last evaluation's plan (after reuse).
    pub fn buffer_count(&self) -> usize {
        match self.linearized {
            Some(p) => self.plans[p].buffers.n_buffers,
            None => self.prog.forward_plan.n_buffers,
        }
    }

    /// Number of instructions the derivative sweeps of the last linearization visit.
    pub fn active_instructions(&self) -> usize {
        self.linearized
            .map_or(0, |p| self.plans[p].active_list.len())
    }

    fn current(&self) -> Result<usize, EvalError> {
        self.linearized.ok_or_else(|| {
            EvalError::Request("call `linearize` before asking for derivatives".into())
        })
    }

    /// Reverse mode: given cotangents of the `of` outputs (in order), returns the
    /// cotangents of the `wrt` inputs, i.e. `sum_j <w_j, d y_j / d x_i>`.
    pub fn vjp(&mut self, cotangents: &[Tensor]) -> Result<Vec<Tensor>, EvalError> {
        self.vjp_sweep(cotangents, false)
    }

    /// [`Evaluator::vjp`]; with `last`, the sweep is the last of this linearization
    /// (operators may consume their saved state, [`DerivArgs::last_sweep`]) and the
    /// linearization is dropped after it, so a later derivative asks for a new one.
    fn vjp_sweep(&mut self, cotangents: &[Tensor], last: bool) -> Result<Vec<Tensor>, EvalError> {
        let p = self.current()?;
        let prog = &*self.prog;
        let plan = &self.plans[p];
        if cotangents.len() != plan.of.len() {
            return Err(EvalError::Request(format!(
                "{} cotangent(s) given for {} output(s)",
                cotangents.len(),
                plan.of.len()
            )));
        }
        let mut cot = std::mem::take(&mut self.slots);
        cot.resize(prog.values.len(), None);
        let result = Self::reverse_sweep(
            prog,
            plan,
            &self.bufs,
            &self.saved,
            self.options.trace_nonfinite || tracing(),
            cotangents,
            &mut cot,
            &self.pool,
            last,
        );
        if last {
            self.linearized = None;
        }
        let mut pool = self.pool.borrow_mut();
        cot.iter_mut()
            .filter_map(Option::take)
            .for_each(|t| pool.give(t.into_data()));
        drop(pool);
        self.slots = cot;
        result
    }

    fn reverse_sweep(
        prog: &Program,
        plan: &DerivPlan,
        bufs: &[Tensor],
        saved: &[Saved],
        trace: bool,
        cotangents: &[Tensor],
        cot: &mut [Option<Tensor>],
        pool: &RefCell<Pool>,
        last: bool,
    ) -> Result<Vec<Tensor>, EvalError> {
        for (&o, w) in plan.of.iter().zip(cotangents) {
            let (name, v) = &prog.outputs[o];
            let shape = &prog.values[*v as usize].shape;
            if w.shape() != shape {
                return Err(EvalError::Request(format!(
                    "cotangent of output `{name}` must have shape {shape}, got {}",
                    w.shape()
                )));
            }
            // A zero cotangent contributes nothing (every vjp is linear in it): leaving
            // it out lets the sweep skip what only that output depends on (the Jacobian
            // seeds one output at a time).
            if w.data().iter().all(|&x| x == 0.0) {
                continue;
            }
            let mut c = pool.borrow_mut().take(w.numel());
            c.copy_from_slice(w.data());
            accumulate(
                &mut cot[*v as usize],
                Tensor::from_parts(w.shape().clone(), c),
                pool,
            );
        }
        let values = ProgramValues { prog, bufs, plan };
        for &k in plan.active_list.iter().rev() {
            let k = k as usize;
            let ins = &prog.instrs[k];
            if ins.outputs.iter().all(|&o| cot[o as usize].is_none()) {
                continue;
            }
            let mut out_cot: SmallVec<[Tensor; 2]> = small(ins.outputs.iter().map(|&o| {
                cot[o as usize]
                    .take()
                    .unwrap_or_else(|| Tensor::zeros(prog.values[o as usize].shape.clone()))
            }));
            let wanted: SmallVec<[bool; 4]> =
                small(ins.inputs.iter().map(|&v| plan.varies[v as usize]));
            let args = deriv_args(&values, saved, pool, k, last);
            let grads = ins
                .op
                .vjp(&args, &mut out_cot, &wanted)
                .map_err(|e| op_err(e, &ins.location))?;
            // Cotangents the operator did not take are spare storage now.
            out_cot.into_iter().for_each(|t| args.recycle(t));
            if grads.len() != ins.inputs.len() {
                return Err(op_err(
                    OpError::invalid(
                        ins.op.name(),
                        format!(
                            "vjp returned {} cotangents for {} inputs",
                            grads.len(),
                            ins.inputs.len()
                        ),
                    ),
                    &ins.location,
                ));
            }
            for (j, g) in grads.into_iter().enumerate() {
                let Some(g) = g else { continue };
                if !wanted[j] {
                    args.recycle(g);
                    continue;
                }
                let v = ins.inputs[j] as usize;
                check_shape(
                    ins.op.name(),
                    "vjp",
                    j,
                    &g,
                    &prog.values[v].shape,
                    &ins.location,
                )?;
                if trace && let Some((index, value)) = first_nonfinite(g.data()) {
                    return Err(EvalError::NonFinite {
                        op: format!("{} (reverse derivative)", ins.op.name()),
                        location: ins.location.clone(),
                        output: j,
                        index,
                        value,
                    });
                }
                accumulate(&mut cot[v], g, pool);
            }
        }
        Ok(plan
            .wrt
            .iter()
            .map(|&i| {
                let v = prog.inputs[i].1 as usize;
                cot[v]
                    .take()
                    .unwrap_or_else(|| Tensor::zeros(prog.values[v].shape.clone()))
            })
            .collect())
    }

    /// Forward mode: given tangents of the `wrt` inputs (in order), returns the tangents
    /// of the `of` outputs, i.e. `sum_i d y_j / d x_i v_i`.
    pub fn jvp(&mut self, tangents: &[Tensor]) -> Result<Vec<Tensor>, EvalError> {
        let p = self.current()?;
        let prog = &*self.prog;
        let plan = &self.plans[p];
        if tangents.len() != plan.wrt.len() {
            return Err(EvalError::Request(format!(
                "{} tangent(s) given for {} input(s)",
                tangents.len(),
                plan.wrt.len()
            )));
        }
        // Slots are reused between sweeps; on an error they are dropped, never left stale.
        let mut tan = std::mem::take(&mut self.slots);
        tan.resize(prog.values.len(), None);
        for (&i, t) in plan.wrt.iter().zip(tangents) {
            let (name, v) = &prog.inputs[i];
            let shape = &prog.values[*v as usize].shape;
            if t.shape() != shape {
                return Err(EvalError::Request(format!(
                    "tangent of input `{name}` must have shape {shape}, got {}",
                    t.shape()
                )));
            }
            accumulate(&mut tan[*v as usize], t.clone(), &self.pool);
        }
        let trace = self.options.trace_nonfinite || tracing();
        let values = ProgramValues {
            prog,
            bufs: &self.bufs,
            plan,
        };
        for &k in &plan.active_list {
            let k = k as usize;
            let ins = &prog.instrs[k];
            if ins.inputs.iter().all(|&v| tan[v as usize].is_none()) {
                continue;
            }
            let outs = {
                let in_tan: SmallVec<[Option<&Tensor>; 4]> =
                    small(ins.inputs.iter().map(|&v| tan[v as usize].as_ref()));
                let args = deriv_args(&values, &self.saved, &self.pool, k, false);
                ins.op
                    .jvp(&args, &in_tan)
                    .map_err(|e| op_err(e, &ins.location))?
            };
            if outs.len() != ins.outputs.len() {
                return Err(op_err(
                    OpError::invalid(
                        ins.op.name(),
                        format!(
                            "jvp returned {} tangents for {} outputs",
                            outs.len(),
                            ins.outputs.len()
                        ),
                    ),
                    &ins.location,
                ));
            }
            for (j, t) in outs.into_iter().enumerate() {
                let o = ins.outputs[j] as usize;
                check_shape(
                    ins.op.name(),
                    "jvp",
                    j,
                    &t,
                    &prog.values[o].shape,
                    &ins.location,
                )?;
                if trace && let Some((index, value)) = first_nonfinite(t.data()) {
                    return Err(EvalError::NonFinite {
                        op: format!("{} (forward derivative)", ins.op.name()),
                        location: ins.location.clone(),
                        output: j,
                        index,
                        value,
                    });
                }
                tan[o] = Some(t);
            }
        }
        let out = plan
            .of
            .iter()
            .map(|&o| {
                let v = prog.outputs[o].1 as usize;
                tan[v]
                    .clone()
                    .unwrap_or_else(|| Tensor::zeros(prog.values[v].shape.clone()))
            })
            .collect();
        let mut pool = self.pool.borrow_mut();
        tan.iter_mut()
            .filter_map(Option::take)
            .for_each(|t| pool.give(t.into_data()));
        drop(pool);
        self.slots = tan;
        Ok(out)
    }

    /// The full Jacobian of outputs `of` with respect to inputs `wrt` at `inputs`.
    /// `inputs`: owned tensors (`&[Tensor]`) or references (`&[&Tensor]`). In reverse
    /// mode its last sweep consumes the linearization (operators move buffers out of
    /// their saved state): call [`Evaluator::linearize`] again before a `vjp` or `jvp`.
    pub fn jacobian<B: Borrow<Tensor>>(
        &mut self,
        inputs: &[B],
        wrt: &[usize],
        of: &[usize],
        mode: Mode,
    ) -> Result<Jacobian, EvalError> {
        self.jacobian_values(inputs, wrt, of, mode).map(|(_, j)| j)
    }

    /// [`Evaluator::jacobian`] with the values of every output at `inputs` (those of the
    /// linearizing forward pass: one forward pass in all).
    /// `inputs`: owned tensors (`&[Tensor]`) or references (`&[&Tensor]`).
    pub fn jacobian_values<B: Borrow<Tensor>>(
        &mut self,
        inputs: &[B],
        wrt: &[usize],
        of: &[usize],
        mode: Mode,
    ) -> Result<(Vec<Tensor>, Jacobian), EvalError> {
        let values = self.linearize(inputs, wrt, of)?;
        let prog = self.prog.clone();
        let plan = &self.plans[self.linearized.expect("just linearized")];
        let shape_of = |v: u32| prog.values[v as usize].shape.clone();
        let blocks = |shapes: Vec<Shape>| {
            let mut off = 0;
            shapes
                .into_iter()
                .map(|s| {
                    let b = (off, s.clone());
                    off += s.numel();
                    b
                })
                .collect::<Vec<_>>()
        };
        let row_blocks = blocks(
            plan.of
                .iter()
                .map(|&o| shape_of(prog.outputs[o].1))
                .collect(),
        );
        let col_blocks = blocks(
            plan.wrt
                .iter()
                .map(|&i| shape_of(prog.inputs[i].1))
                .collect(),
        );
        let rows: usize = row_blocks.iter().map(|b| b.1.numel()).sum();
        let cols: usize = col_blocks.iter().map(|b| b.1.numel()).sum();
        let mode = match mode {
            Mode::Auto if !plan.all_jvp || rows <= cols => Mode::Reverse,
            Mode::Auto => Mode::Forward,
            m => m,
        };
        let mut data;
        match mode {
            Mode::Reverse => {
                // Rows in order, each the concatenated input cotangents (the column
                // blocks are the inputs in order): written once, never zero-filled; one
                // row of one input is the cotangent's own buffer.
                data = Vec::new();
                for (bo, (_, rs)) in row_blocks.iter().enumerate() {
                    for e in 0..rs.numel() {
                        let mut w: Vec<Tensor> = row_blocks
                            .iter()
                            .map(|(_, s)| Tensor::zeros(s.clone()))
                            .collect();
                        w[bo].data_mut()[e] = 1.0;
                        let last = bo + 1 == row_blocks.len() && e + 1 == rs.numel();
                        let g = self.vjp_sweep(&w, last)?;
                        if rows == 1 && g.len() == 1 {
                            data = g
                                .into_iter()
                                .next()
                                .map(Tensor::into_data)
                                .unwrap_or_default();
                            continue;
                        }
                        data.reserve(rows * cols - data.len());
                        for gi in &g {
                            data.extend_from_slice(gi.data());
                        }
                    }
                }
            }
            _ => {
                data = vec![0.0; rows * cols];
                for (bi, (c0, cs)) in col_blocks.iter().enumerate() {
                    for e in 0..cs.numel() {
                        let mut v: Vec<Tensor> = col_blocks
                            .iter()
                            .map(|(_, s)| Tensor::zeros(s.clone()))
                            .collect();
                        v[bi].data_mut()[e] = 1.0;
                        let t = self.jvp(&v)?;
                        for ((r0, _), ti) in row_blocks.iter().zip(&t) {
                            for (r, x) in ti.data().iter().enumerate() {
                                data[(r0 + r) * cols + c0 + e] = *x;
                            }
                        }
                    }
                }
            }
        }
        Ok((
            values,
            Jacobian {
                rows,
                cols,
                data,
                mode,
                row_blocks,
                col_blocks,
            },
        ))
    }

    /// The gradient of the scalar output `of` with respect to inputs `wrt` (one reverse
    /// sweep, which consumes the linearization as [`Evaluator::jacobian`]'s last does),
    /// with the output's value.
    /// `inputs`: owned tensors (`&[Tensor]`) or references (`&[&Tensor]`).
    pub fn gradient<B: Borrow<Tensor>>(
        &mut self,
        inputs: &[B],
        wrt: &[usize],
        of: usize,
    ) -> Result<(f64, Vec<Tensor>), EvalError> {
        let out = self.linearize(inputs, wrt, &[of])?;
        let y = out[of].item().ok_or_else(|| {
            EvalError::Request(format!(
                "gradient needs a scalar output; `{}` has shape {}",
                self.prog.outputs[of].0,
                out[of].shape()
            ))
        })?;
        let g = self.vjp_sweep(&[Tensor::full(out[of].shape().clone(), 1.0)], true)?;
        Ok((y, g))
    }
}

/// The program's values during a derivative sweep: constants, and the buffers the plan
/// retained ([`ValueLookup`] for the operators' [`DerivArgs`]).
struct ProgramValues<'a> {
    prog: &'a Program,
    bufs: &'a [Tensor],
    plan: &'a DerivPlan,
}

impl ValueLookup for ProgramValues<'_> {
    fn value(&self, v: u32) -> Option<&Tensor> {
        let v = v as usize;
        match self.prog.values[v].def {
            Def::Const(c) => Some(&*self.prog.consts[c]),
            _ if self.plan.retained[v] && self.plan.buffers.buf_of[v] != NO_BUFFER => {
                Some(&self.bufs[self.plan.buffers.buf_of[v] as usize])
            }
            _ => None,
        }
    }

    fn shape(&self, v: u32) -> &Shape {
        &self.prog.values[v as usize].shape
    }
}

/// The derivative arguments of instruction `k`: values are looked up in the program's
/// buffers only when the operator asks for them.
fn deriv_args<'a>(
    values: &'a ProgramValues<'a>,
    saved: &'a [Saved],
    pool: &'a RefCell<Pool>,
    k: usize,
    last_sweep: bool,
) -> DerivArgs<'a> {
    let ins = &values.prog.instrs[k];
    DerivArgs {
        op: ins.op.name(),
        source: Source::Lookup {
            values,
            inputs: &ins.inputs,
            outputs: &ins.outputs,
        },
        saved: saved[k].as_deref(),
        pool: Some(pool),
        last_sweep,
    }
}

/// Collects into a `SmallVec` by pushing (cheaper than `collect` for the short lists of
/// one instruction's operands).
#[inline]
fn small<A: smallvec::Array>(it: impl Iterator<Item = A::Item>) -> SmallVec<A> {
    let mut s = SmallVec::new();
    for x in it {
        s.push(x);
    }
    s
}

fn accumulate(slot: &mut Option<Tensor>, g: Tensor, pool: &RefCell<Pool>) {
    match slot {
        Some(s) => {
            s.add_assign(&g);
            pool.borrow_mut().give(g.into_data());
        }
        None => *slot = Some(g),
    }
}

fn check_shape(
    op: &str,
    mode: &str,
    j: usize,
    t: &Tensor,
    want: &Shape,
    loc: &Location,
) -> Result<(), EvalError> {
    if t.shape() == want {
        Ok(())
    } else {
        Err(op_err(
            OpError::invalid(
                op,
                format!(
                    "{mode} result {j} has shape {} instead of {want}",
                    t.shape()
                ),
            ),
            loc,
        ))
    }
}
