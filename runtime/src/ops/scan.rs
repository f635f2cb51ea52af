//! A rolled loop: a body sub-program applied for `steps` steps to a carried state, with
//! per-step inputs (slices `xs[t]` of tensors whose leading dimension is the step count),
//! loop-invariant parameters, and per-step outputs that are stacked (`[steps, ...]`),
//! summed or averaged over the steps (running reductions store nothing per step).
//!
//! ```text
//! c_{t+1}, y_t = body(c_t, xs[t], p)        t = 0 .. steps-1
//! outputs: c_steps,  stack_t y_t | sum_t y_t | (1/steps) sum_t y_t
//! ```
//!
//! The graph is never unrolled. The reverse sweep is checkpointed: the forward pass keeps
//! the carried state at the start of every segment of `K` steps (by default
//! `K = ceil(sqrt(steps))`); the reverse sweep goes over the segments backward, recomputes
//! each segment forward from its checkpoint keeping that segment's linearizations, and
//! runs the body's own reverse sweep step by step:
//!
//! ```text
//! cbar_t = (d body / d c_t)^T [cbar_{t+1}, ybar_t],   pbar += (d body / d p)^T [...],
//! xsbar[t] = (d body / d xs_t)^T [...]
//! ```
//!
//! Peak memory is `steps / K` checkpoints plus `K` linearized steps, i.e. it grows like
//! the square root of the step count, at the price of one extra forward pass. Forward
//! mode recomputes the loop with tangents and stores nothing per step.
//!
//! A body of scalars that the fusion pass compiles into one kernel takes the *scalar
//! path*: the loop runs the kernel's register machine directly (no evaluator per step)
//! and a linearizing pass keeps every step's partial derivatives (up to 32 MB; a longer
//! loop takes the checkpointed path). When every body output is computed by the kernel,
//! the loop runs in *blocks*: one kernel that is the body repeated about `256 / steps of
//! the body` times, each iteration reading the previous one's registers as its carries
//! ([`Scan::unrolled`]).

use crate::error::{EvalError, OpError};
use crate::eval::Evaluator;
use crate::operator::{
    DerivArgs, InputCotangents, InputUse, Operator, OutputTangents, Saved, Uses,
};
use crate::ops::fused::{Fused, Regs};
use crate::program::{Def, Program};
use crate::shape::Shape;
use crate::tensor::Tensor;
use std::sync::{Arc, Mutex};

/// The role of one input of the loop body.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyInput {
    /// Carried state number `i` (its next value is body output `i`).
    Carry(usize),
    /// Per-step input number `j`: row `t` of scan input `xs[j]`.
    Step(usize),
    /// Loop-invariant parameter number `k`.
    Param(usize),
}

/// How a per-step output of the body becomes an output of the scan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Accumulate {
    /// All steps stacked along a new leading dimension.
    Stack,
    /// The sum over the steps.
    Sum,
    /// The mean over the steps.
    Mean,
}

/// A rolled loop over a body program.
pub struct Scan {
    name: String,
    body: Arc<Program>,
    roles: Vec<BodyInput>,
    n_carry: usize,
    n_xs: usize,
    n_params: usize,
    acc: Vec<Accumulate>,
    steps: usize,
    every: usize,
    /// Body input position of each carry, per-step input and parameter.
    carry_pos: Vec<usize>,
    xs_pos: Vec<usize>,
    param_pos: Vec<usize>,
    spare: Mutex<Option<Evaluator>>,
    /// The register-machine form of a body of scalars that is one fused kernel.
    fast: Option<ScalarBody>,
    /// The scalar body unrolled into blocks of iterations, when it can be.
    block: Option<Block>,
}

/// Where a value of a scalar body comes from.
#[derive(Clone, Copy, Debug)]
enum Src {
    /// Body input number `p`.
    In(usize),
    /// A constant.
    K(f64),
    /// A register of the kernel.
    Reg(usize),
}

/// A body whose inputs and outputs are scalars and whose program is one scalar fused
/// kernel: the loop runs the kernel's registers directly, with no evaluator per step.
#[derive(Debug)]
struct ScalarBody {
    kernel: Arc<Fused>,
    /// The source of each kernel input (a body input or a constant).
    kin: Vec<Src>,
    /// The source of each body output.
    bout: Vec<Src>,
}

/// Where a load of a [`Block`] kernel comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
enum BlockSrc {
    /// The carried state `c` at the block's first iteration.
    Carry(usize),
    /// Per-step input `x` at iteration `u` of the block.
    Xs(usize, usize),
    /// Parameter `q`.
    Param(usize),
    /// A constant.
    K(f64),
}

/// `unroll` iterations of a scalar body as one kernel: each iteration's carried states
/// are the previous iteration's registers inside it, so the loop's per-iteration
/// bookkeeping (loading the carries, reading the outputs) is paid once per block and the
/// serial chain has no copy between iterations. The steps are the body's, iteration after
/// iteration, so a block's partials are its iterations' partials in order.
#[derive(Debug)]
struct Block {
    kernel: Arc<Fused>,
    unroll: usize,
    /// The source of each load of the kernel.
    src: Vec<BlockSrc>,
    /// Number of per-step outputs: kernel output `u * n_acc + k` is per-step output `k` at
    /// iteration `u`, and `unroll * n_acc + c` the next carried state `c`.
    n_acc: usize,
}

/// A block unrolls a scalar body to about this many steps.
const BLOCK_STEPS: usize = 256;

impl Block {
    /// The block form of a scalar body with these input roles, when every body output is
    /// a register of the body's kernel (`None` otherwise, or when the body is too long to
    /// gain from unrolling).
    fn of(fast: &ScalarBody, roles: &[BodyInput], n_carry: usize) -> Option<Block> {
        let k = &fast.kernel;
        let n_steps = k.len();
        let unroll = BLOCK_STEPS / n_steps.max(1);
        if unroll < 2 {
            return None;
        }
        let regs: Vec<usize> = fast
            .bout
            .iter()
            .map(|s| match *s {
                Src::Reg(i) => Some(i),
                _ => None,
            })
            .collect::<Option<_>>()?;
        let n_in = k.n_loads();
        // Each body load at each iteration: a block load, or (a carry after the first
        // iteration) the previous iteration's register of the carry's next value.
        enum Map {
            Load(BlockSrc),
            Prev(usize),
        }
        let map = |j: usize, u: usize| -> Map {
            match fast.kin[j] {
                Src::In(p) => match roles[p] {
                    BodyInput::Carry(c) if u > 0 => Map::Prev(regs[c]),
                    BodyInput::Carry(c) => Map::Load(BlockSrc::Carry(c)),
                    BodyInput::Step(x) => Map::Load(BlockSrc::Xs(x, u)),
                    BodyInput::Param(q) => Map::Load(BlockSrc::Param(q)),
                },
                Src::K(v) => Map::Load(BlockSrc::K(v)),
                Src::Reg(_) => Map::Load(BlockSrc::K(0.0)),
            }
        };
        let mut src: Vec<BlockSrc> = Vec::new();
        let mut load_of = vec![vec![0u32; n_in]; unroll];
        for (u, ids) in load_of.iter_mut().enumerate() {
            for (j, id) in ids.iter_mut().enumerate() {
                if let Map::Load(b) = map(j, u) {
                    let same = |s: &BlockSrc| match (s, &b) {
                        (BlockSrc::K(x), BlockSrc::K(y)) => x.to_bits() == y.to_bits(),
                        (s, b) => s == b,
                    };
                    *id = match src.iter().position(same) {
                        Some(i) => i as u32,
                        None => {
                            src.push(b);
                            src.len() as u32 - 1
                        }
                    };
                }
            }
        }
        let n_loads = src.len();
        let step_id = |u: usize, i: usize| (n_loads + u * n_steps + (i - n_in)) as u32;
        let id = |i: u32, u: usize| -> u32 {
            let i = i as usize;
            if i >= n_in {
                return step_id(u, i);
            }
            match map(i, u) {
                Map::Prev(r) => step_id(u - 1, r),
                Map::Load(_) => load_of[u][i],
            }
        };
        let mut steps = Vec::with_capacity(unroll * n_steps);
        let mut members = Vec::with_capacity(unroll * n_steps);
        for u in 0..unroll {
            for (s, st) in k.steps().iter().enumerate() {
                let mut st = st.clone();
                st.a = id(st.a, u);
                st.b = id(st.b, u);
                steps.push(st);
                members.push(k.step_members(s));
            }
        }
        let n_acc = regs.len() - n_carry;
        let mut outputs = Vec::with_capacity(unroll * n_acc + n_carry);
        for u in 0..unroll {
            outputs.extend(regs[n_carry..].iter().map(|&r| step_id(u, r)));
        }
        outputs.extend(regs[..n_carry].iter().map(|&r| step_id(unroll - 1, r)));
        let out_shapes = vec![Shape::scalar(); outputs.len()];
        let kernel = Fused::new(
            (0..n_loads as u32).map(|j| (j, 0)).collect(),
            &vec![1; n_loads],
            steps,
            outputs,
            out_shapes,
            1,
            vec![false; n_loads],
            members,
        );
        Some(Block {
            kernel: Arc::new(kernel),
            unroll,
            src,
            n_acc,
        })
    }
}

/// A scalar body keeps every step's partials for the reverse sweep while they take at
/// most this many values (32 MB); longer loops use the checkpointed evaluator path.
const FAST_KEEP_LIMIT: usize = 1 << 22;

/// The partials of every step of a loop run by the scalar path (a buffer on loan from
/// the body kernel's spares, returned when the linearization is dropped).
struct ScalarSaved {
    parts: Regs,
}

impl ScalarBody {
    /// The scalar form of `body`, if it has one.
    fn of(body: &Program) -> Option<ScalarBody> {
        if body.instrs.len() != 1 {
            return None;
        }
        let ins = &body.instrs[0];
        let kernel = ins
            .kernel
            .clone()
            .filter(|k| k.is_scalar() && !k.has_views())?;
        if body.values.iter().any(|v| v.shape.numel() != 1) {
            return None;
        }
        let src = |v: u32| -> Option<Src> {
            match body.values[v as usize].def {
                Def::Input(p) => Some(Src::In(p)),
                Def::Const(c) => Some(Src::K(body.consts[c].data()[0])),
                Def::Instr(_) => {
                    let o = ins.outputs.iter().position(|&x| x == v)?;
                    Some(Src::Reg(kernel.output_ids()[o] as usize))
                }
            }
        };
        let kin = ins
            .inputs
            .iter()
            .map(|&v| match src(v)? {
                Src::Reg(_) => None,
                s => Some(s),
            })
            .collect::<Option<Vec<_>>>()?;
        let bout = body
            .outputs
            .iter()
            .map(|&(_, v)| src(v))
            .collect::<Option<Vec<_>>>()?;
        Some(ScalarBody { kernel, kin, bout })
    }
}

impl std::fmt::Debug for Scan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Scan")
            .field("name", &self.name)
            .field("steps", &self.steps)
            .field("roles", &self.roles)
            .field("accumulate", &self.acc)
            .finish_non_exhaustive()
    }
}

/// Checkpoints kept by the forward pass.
struct ScanSaved {
    checkpoints: Vec<Vec<Tensor>>,
    evs: Mutex<Vec<Evaluator>>,
}

fn positions(roles: &[BodyInput], pick: impl Fn(BodyInput) -> Option<usize>) -> Option<Vec<usize>> {
    let mut found: Vec<(usize, usize)> = roles
        .iter()
        .enumerate()
        .filter_map(|(pos, r)| pick(*r).map(|i| (i, pos)))
        .collect();
    found.sort();
    // Numbers must be 0, 1, 2, ... each once.
    found
        .iter()
        .enumerate()
        .all(|(k, (i, _))| *i == k)
        .then(|| found.into_iter().map(|(_, p)| p).collect())
}

impl Scan {
    /// A loop named `name` (a label for errors) running `body` for `steps` steps.
    /// `roles[i]` says what body input `i` is; the first `n_carry` body outputs are the
    /// next carried states (shaped like the carries) and the others per-step outputs,
    /// accumulated as `accumulate` says. `checkpoint_every` is the segment length of the
    /// reverse sweep (`None`: the square root of `steps`).
    pub fn new(
        name: &str,
        body: Arc<Program>,
        roles: Vec<BodyInput>,
        accumulate: Vec<Accumulate>,
        steps: usize,
        checkpoint_every: Option<usize>,
    ) -> Result<Self, OpError> {
        let bad = |m: String| OpError::invalid(name, m);
        if roles.len() != body.n_inputs() {
            return Err(bad(format!(
                "{} input role(s) for a body with {} input(s)",
                roles.len(),
                body.n_inputs()
            )));
        }
        let carry_pos = positions(&roles, |r| match r {
            BodyInput::Carry(i) => Some(i),
            _ => None,
        })
        .ok_or_else(|| bad("carried states must be numbered 0, 1, ... once each".into()))?;
        let xs_pos = positions(&roles, |r| match r {
            BodyInput::Step(i) => Some(i),
            _ => None,
        })
        .ok_or_else(|| bad("per-step inputs must be numbered 0, 1, ... once each".into()))?;
        let param_pos = positions(&roles, |r| match r {
            BodyInput::Param(i) => Some(i),
            _ => None,
        })
        .ok_or_else(|| bad("parameters must be numbered 0, 1, ... once each".into()))?;
        let n_carry = carry_pos.len();
        if body.n_outputs() != n_carry + accumulate.len() {
            return Err(bad(format!(
                "the body has {} output(s); expected {n_carry} next state(s) and {} per-step output(s)",
                body.n_outputs(),
                accumulate.len()
            )));
        }
        let ins: Vec<&Shape> = body.inputs().map(|(_, s)| s).collect();
        let outs: Vec<&Shape> = body.outputs().map(|(_, s)| s).collect();
        for (c, &p) in carry_pos.iter().enumerate() {
            if ins[p] != outs[c] {
                return Err(bad(format!(
                    "the next value of carried state {c} has shape {} but the state has shape {}",
                    outs[c], ins[p]
                )));
            }
        }
        if steps == 0 {
            return Err(bad("a loop needs at least one step".into()));
        }
        let every = checkpoint_every
            .unwrap_or_else(|| (steps as f64).sqrt().ceil() as usize)
            .clamp(1, steps);
        let fast = ScalarBody::of(&body);
        let block = fast.as_ref().and_then(|f| Block::of(f, &roles, n_carry));
        Ok(Scan {
            name: name.to_string(),
            n_carry,
            n_xs: xs_pos.len(),
            n_params: param_pos.len(),
            body,
            roles,
            acc: accumulate,
            steps,
            every,
            carry_pos,
            xs_pos,
            param_pos,
            spare: Mutex::new(None),
            fast,
            block,
        })
    }

    /// The number of steps.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Whether the loop runs on the scalar path: a body of scalars compiled into one
    /// fused kernel runs as a register machine, without an evaluator per step (a
    /// linearizing pass keeps every step's partial derivatives when they fit in 32 MB).
    pub fn scalar_path(&self) -> bool {
        self.fast.is_some()
    }

    /// How many iterations the scalar path runs as one unrolled kernel (a block, see the module docs): 1 when
    /// it runs one iteration at a time (a body output that is a body input or a constant,
    /// or a body too long to gain), 0 off the scalar path.
    pub fn unrolled(&self) -> usize {
        match (&self.fast, &self.block) {
            (None, _) => 0,
            (Some(_), None) => 1,
            (Some(_), Some(b)) => b.unroll,
        }
    }

    /// The checkpoint interval of the reverse sweep.
    pub fn checkpoint_every(&self) -> usize {
        self.every
    }

    fn inner(&self, t: usize, e: EvalError) -> OpError {
        OpError::numerical(&self.name, format!("loop body failed at step {t}: {e}"))
    }

    fn body_shape(&self, pos: usize) -> Shape {
        self.body
            .inputs()
            .nth(pos)
            .map(|(_, s)| s.clone())
            .unwrap_or_default()
    }

    /// Body inputs with the parameters in place and zeroed per-step slots.
    fn body_inputs(&self, inputs: &[&Tensor]) -> Vec<Tensor> {
        let mut bin: Vec<Tensor> = (0..self.roles.len())
            .map(|p| Tensor::zeros(self.body_shape(p)))
            .collect();
        for (k, &p) in self.param_pos.iter().enumerate() {
            bin[p] = inputs[self.n_carry + self.n_xs + k].clone();
        }
        bin
    }

    /// Puts the carried state and step `t` of the per-step inputs into `bin`.
    fn set_step(&self, bin: &mut [Tensor], carry: Vec<Tensor>, inputs: &[&Tensor], t: usize) {
        for (c, v) in carry.into_iter().enumerate() {
            bin[self.carry_pos[c]] = v;
        }
        for (j, &p) in self.xs_pos.iter().enumerate() {
            let dst = bin[p].data_mut();
            let n = dst.len();
            dst.copy_from_slice(&inputs[self.n_carry + j].data()[t * n..(t + 1) * n]);
        }
    }

    fn take_carry(&self, out: &mut Vec<Tensor>) -> Vec<Tensor> {
        out.drain(..self.n_carry).collect()
    }

    /// Copies step `t` of the per-step inputs into their slots of `bin`.
    fn set_xs(&self, bin: &mut [Tensor], inputs: &[&Tensor], t: usize) {
        for (j, &p) in self.xs_pos.iter().enumerate() {
            let dst = bin[p].data_mut();
            let n = dst.len();
            dst.copy_from_slice(&inputs[self.n_carry + j].data()[t * n..(t + 1) * n]);
        }
    }

    /// Moves the next states (the first body outputs) into the carry slots of `bin`; the
    /// previous states go to `out`, as storage for the next step.
    fn advance(&self, bin: &mut [Tensor], out: &mut [Tensor]) {
        for (c, &p) in self.carry_pos.iter().enumerate() {
            std::mem::swap(&mut bin[p], &mut out[c]);
        }
    }

    /// Adds per-step output `k` at step `t` into the scan's output.
    fn accumulate(&self, outputs: &mut [Tensor], k: usize, t: usize, y: &Tensor) {
        let o = outputs[self.n_carry + k].data_mut();
        match self.acc[k] {
            Accumulate::Stack => {
                let n = y.numel();
                o[t * n..(t + 1) * n].copy_from_slice(y.data());
            }
            Accumulate::Sum | Accumulate::Mean => {
                o.iter_mut().zip(y.data()).for_each(|(a, b)| *a += b)
            }
        }
    }

    fn finish(&self, outputs: &mut [Tensor]) {
        for (k, a) in self.acc.iter().enumerate() {
            if *a == Accumulate::Mean {
                outputs[self.n_carry + k].scale(1.0 / self.steps as f64);
            }
        }
    }
}

impl Scan {
    /// Which loads of the scalar body's kernel carry derivatives when the scan's inputs
    /// flagged in `varies` do (`None`: all of them). Carries always do: a later state
    /// depends on the parameters through them.
    fn kernel_varies(&self, fast: &ScalarBody, varies: Option<&[bool]>) -> Vec<bool> {
        let role = |p: usize| match (self.roles[p], varies) {
            (_, None) | (BodyInput::Carry(_), _) => true,
            (BodyInput::Step(j), Some(v)) => v[self.n_carry + j],
            (BodyInput::Param(q), Some(v)) => v[self.n_carry + self.n_xs + q],
        };
        fast.kin
            .iter()
            .map(|s| matches!(*s, Src::In(p) if role(p)))
            .collect()
    }

    /// The loop on the scalar path (see [`ScalarBody`]): `None` when it does not apply
    /// (no scalar form, non-finite tracing on, or too many steps to keep). With `varies`
    /// (a linearizing pass: which inputs carry derivatives), keeps every step's partials.
    fn forward_scalar(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        varies: Option<Option<&[bool]>>,
    ) -> Option<Saved> {
        let fast = self.fast.as_ref()?;
        if crate::eval::tracing() {
            return None;
        }
        let k = &fast.kernel;
        let per = 2 * k.len();
        if varies.is_some()
            && self
                .steps
                .checked_mul(per)
                .is_none_or(|m| m > FAST_KEEP_LIMIT)
        {
            return None;
        }
        let mut bin = vec![0.0; self.roles.len()];
        for (c, &p) in self.carry_pos.iter().enumerate() {
            bin[p] = inputs[c].data()[0];
        }
        for (j, &p) in self.param_pos.iter().enumerate() {
            bin[p] = inputs[self.n_carry + self.n_xs + j].data()[0];
        }
        for o in outputs[self.n_carry..].iter_mut() {
            o.data_mut().fill(0.0);
        }
        // Constant and parameter loads are set once; carries and per-step inputs are
        // loaded at every step.
        let mut r = vec![0.0; k.n_registers()];
        let mut moving = Vec::new();
        for (j, src) in fast.kin.iter().enumerate() {
            match *src {
                Src::In(p) if matches!(self.roles[p], BodyInput::Param(_)) => r[j] = bin[p],
                Src::In(p) => moving.push((j, p)),
                Src::K(v) => r[j] = v,
                // Kernel inputs are body inputs or constants (`ScalarBody::of`).
                Src::Reg(_) => {}
            }
        }
        let varying = varies.map(|v| {
            let (ids, _, _) = k.sweep_masks(&self.kernel_varies(fast, v));
            ids
        });
        let mut parts = k.scratch(if varying.is_some() {
            self.steps * per
        } else {
            0
        });
        let mut t0 = 0;
        if let Some(bk) = &self.block {
            t0 = self.forward_blocks(bk, inputs, outputs, &mut bin, &mut parts.data, varies);
        }
        let mut y = vec![0.0; fast.bout.len()];
        for t in t0..self.steps {
            for (j, &p) in self.xs_pos.iter().enumerate() {
                bin[p] = inputs[self.n_carry + j].data()[t];
            }
            for &(j, p) in &moving {
                r[j] = bin[p];
            }
            match &varying {
                Some(v) => {
                    let d = &mut parts.data[t * per..(t + 1) * per];
                    // Tracing is off here, so the linearization cannot fail.
                    k.scalar_linearize(&mut r, d, v, false).ok()?;
                }
                None => k.run_scalar(&mut r),
            }
            for (v, src) in y.iter_mut().zip(&fast.bout) {
                *v = match *src {
                    Src::In(p) => bin[p],
                    Src::K(v) => v,
                    Src::Reg(i) => r[i],
                };
            }
            for (c, &p) in self.carry_pos.iter().enumerate() {
                bin[p] = y[c];
            }
            for (kk, a) in self.acc.iter().enumerate() {
                let o = outputs[self.n_carry + kk].data_mut();
                match a {
                    Accumulate::Stack => o[t] = y[self.n_carry + kk],
                    _ => o[0] += y[self.n_carry + kk],
                }
            }
        }
        self.finish(outputs);
        for (c, &p) in self.carry_pos.iter().enumerate() {
            outputs[c].data_mut()[0] = bin[p];
        }
        Some(
            varying
                .map(|_| Box::new(ScalarSaved { parts }) as Box<dyn std::any::Any + Send + Sync>),
        )
    }

    /// The whole blocks of the loop on the scalar path (see [`Block`]): runs them from the
    /// carries in `bin` (left there at the end), accumulating the per-step outputs and,
    /// with `varies`, writing their partials into `parts`; returns the steps done.
    fn forward_blocks(
        &self,
        bk: &Block,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        bin: &mut [f64],
        parts: &mut [f64],
        varies: Option<Option<&[bool]>>,
    ) -> usize {
        let k = &bk.kernel;
        let (u_n, n_acc) = (bk.unroll, bk.n_acc);
        let blocks = self.steps / u_n;
        let mut r = vec![0.0; k.n_registers()];
        for (j, s) in bk.src.iter().enumerate() {
            match *s {
                BlockSrc::Param(q) => r[j] = inputs[self.n_carry + self.n_xs + q].data()[0],
                BlockSrc::K(v) => r[j] = v,
                _ => {}
            }
        }
        let varying = varies.map(|v| k.sweep_masks(&self.block_varies(bk, v)).0);
        let per = 2 * k.len();
        let outs = k.output_ids();
        for b in 0..blocks {
            for (j, s) in bk.src.iter().enumerate() {
                match *s {
                    BlockSrc::Carry(c) => r[j] = bin[self.carry_pos[c]],
                    BlockSrc::Xs(x, u) => r[j] = inputs[self.n_carry + x].data()[b * u_n + u],
                    _ => {}
                }
            }
            match &varying {
                Some(v) => {
                    let d = &mut parts[b * per..(b + 1) * per];
                    // Tracing is off on the scalar path, so this cannot fail.
                    let _ = k.scalar_linearize(&mut r, d, v, false);
                }
                None => k.run_scalar(&mut r),
            }
            for u in 0..u_n {
                let t = b * u_n + u;
                for (kk, a) in self.acc.iter().enumerate() {
                    let y = r[outs[u * n_acc + kk] as usize];
                    let o = outputs[self.n_carry + kk].data_mut();
                    match a {
                        Accumulate::Stack => o[t] = y,
                        _ => o[0] += y,
                    }
                }
            }
            for (c, &p) in self.carry_pos.iter().enumerate() {
                bin[p] = r[outs[u_n * n_acc + c] as usize];
            }
        }
        blocks * u_n
    }

    /// Which loads of a block kernel carry derivatives when the scan's inputs flagged in
    /// `varies` do (`None`: all); carries always do.
    fn block_varies(&self, bk: &Block, varies: Option<&[bool]>) -> Vec<bool> {
        bk.src
            .iter()
            .map(|s| match (*s, varies) {
                (BlockSrc::K(_), _) => false,
                (_, None) | (BlockSrc::Carry(_), _) => true,
                (BlockSrc::Xs(x, _), Some(v)) => v[self.n_carry + x],
                (BlockSrc::Param(q), Some(v)) => v[self.n_carry + self.n_xs + q],
            })
            .collect()
    }

    /// The reverse sweep of the whole blocks (after the remaining steps' sweep): `cbar`
    /// holds the carries' cotangents after the last block on entry and the initial ones on
    /// return.
    #[allow(clippy::too_many_arguments)]
    fn vjp_blocks(
        &self,
        bk: &Block,
        all: &[f64],
        cot: &[Tensor],
        wanted: &[bool],
        cbar: &mut [f64],
        xsbar: &mut [Option<Vec<f64>>],
        pbar: &mut [f64],
    ) {
        let k = &bk.kernel;
        let (u_n, n_acc) = (bk.unroll, bk.n_acc);
        let blocks = self.steps / u_n;
        let kin_wanted = self.block_varies(bk, Some(wanted));
        let (_, live, first) = k.sweep_masks(&kin_wanted);
        let per = 2 * k.len();
        let inv = 1.0 / self.steps as f64;
        let outs = k.output_ids();
        let n_loads = k.n_loads();
        let mut g = vec![0.0; k.n_registers()];
        for b in (0..blocks).rev() {
            g[..n_loads].fill(0.0);
            for &o in outs {
                g[o as usize] = 0.0;
            }
            for (pos, &o) in outs.iter().enumerate() {
                let w = if pos < u_n * n_acc {
                    let (u, kk) = (pos / n_acc, pos % n_acc);
                    let c = cot[self.n_carry + kk].data();
                    match self.acc[kk] {
                        Accumulate::Stack => c[b * u_n + u],
                        Accumulate::Sum => c[0],
                        Accumulate::Mean => c[0] * inv,
                    }
                } else {
                    cbar[pos - u_n * n_acc]
                };
                g[o as usize] += w;
            }
            k.scalar_reverse(&all[b * per..(b + 1) * per], &mut g, &live, &first);
            cbar.fill(0.0);
            for (j, s) in bk.src.iter().enumerate() {
                if !kin_wanted[j] {
                    continue;
                }
                match *s {
                    BlockSrc::Carry(c) => cbar[c] += g[j],
                    BlockSrc::Xs(x, u) => {
                        if let Some(xb) = xsbar[x].as_mut() {
                            xb[b * u_n + u] = g[j];
                        }
                    }
                    BlockSrc::Param(q) => pbar[q] += g[j],
                    BlockSrc::K(_) => {}
                }
            }
        }
    }

    /// The reverse sweep of the scalar path over the partials of every step.
    fn vjp_scalar(
        &self,
        fast: &ScalarBody,
        all: &[f64],
        inputs: &[&Tensor],
        cot: &[Tensor],
        wanted: &[bool],
    ) -> InputCotangents {
        let k = &fast.kernel;
        let n_ids = k.n_registers();
        let per = 2 * k.len();
        let kin_wanted = self.kernel_varies(fast, Some(wanted));
        let (_, live, first) = k.sweep_masks(&kin_wanted);
        let mut cbar: Vec<f64> = cot[..self.n_carry].iter().map(|c| c.data()[0]).collect();
        let inv = 1.0 / self.steps as f64;
        let ycot: Vec<&[f64]> = cot[self.n_carry..].iter().map(|c| c.data()).collect();
        let mut xsbar: Vec<Option<Vec<f64>>> = (0..self.n_xs)
            .map(|j| wanted[self.n_carry + j].then(|| vec![0.0; self.steps]))
            .collect();
        let mut pbar = vec![0.0; self.n_params];
        let mut g = vec![0.0; n_ids];
        let mut binbar = vec![0.0; self.roles.len()];
        let t0 = self
            .block
            .as_ref()
            .map_or(0, |bk| self.steps / bk.unroll * bk.unroll);
        for t in (t0..self.steps).rev() {
            let d = &all[t * per..(t + 1) * per];
            g.fill(0.0);
            binbar.fill(0.0);
            for (o, src) in fast.bout.iter().enumerate() {
                let w = if o < self.n_carry {
                    cbar[o]
                } else {
                    let kk = o - self.n_carry;
                    match self.acc[kk] {
                        Accumulate::Stack => ycot[kk][t],
                        Accumulate::Sum => ycot[kk][0],
                        Accumulate::Mean => ycot[kk][0] * inv,
                    }
                };
                match *src {
                    Src::Reg(i) => g[i] += w,
                    Src::In(p) => binbar[p] += w,
                    Src::K(_) => {}
                }
            }
            k.scalar_reverse(d, &mut g, &live, &first);
            for (i, src) in fast.kin.iter().enumerate() {
                if let Src::In(p) = *src
                    && kin_wanted[i]
                {
                    binbar[p] += g[i];
                }
            }
            for (c, &p) in self.carry_pos.iter().enumerate() {
                cbar[c] = binbar[p];
            }
            for (j, &p) in self.xs_pos.iter().enumerate() {
                if let Some(x) = xsbar[j].as_mut() {
                    x[t] = binbar[p];
                }
            }
            for (q, &p) in self.param_pos.iter().enumerate() {
                pbar[q] += binbar[p];
            }
        }
        if let Some(bk) = &self.block {
            self.vjp_blocks(bk, all, cot, wanted, &mut cbar, &mut xsbar, &mut pbar);
        }
        let tensor = |i: usize, d: Vec<f64>| Tensor::from_parts(inputs[i].shape().clone(), d);
        let mut out = InputCotangents::new();
        for (c, v) in cbar.into_iter().enumerate() {
            out.push(wanted[c].then(|| tensor(c, vec![v])));
        }
        for (j, x) in xsbar.into_iter().enumerate() {
            out.push(x.map(|d| tensor(self.n_carry + j, d)));
        }
        for (q, v) in pbar.into_iter().enumerate() {
            let i = self.n_carry + self.n_xs + q;
            out.push(wanted[i].then(|| tensor(i, vec![v])));
        }
        out
    }
}

impl Operator for Scan {
    fn name(&self) -> &str {
        &self.name
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        let n = self.n_carry + self.n_xs + self.n_params;
        if inputs.len() != n {
            return Err(OpError::arity(&self.name, n.to_string(), inputs.len()));
        }
        let check = |i: usize, want: Shape, what: &str| {
            if *inputs[i] != want {
                Err(OpError::shape(
                    &self.name,
                    inputs,
                    format!("{what} (input {i}) must have shape {want}"),
                ))
            } else {
                Ok(())
            }
        };
        for (c, &p) in self.carry_pos.iter().enumerate() {
            check(c, self.body_shape(p), "the initial state")?;
        }
        for (j, &p) in self.xs_pos.iter().enumerate() {
            let mut d = vec![self.steps];
            d.extend_from_slice(self.body_shape(p).dims());
            check(self.n_carry + j, Shape::new(&d), "a per-step input")?;
        }
        for (k, &p) in self.param_pos.iter().enumerate() {
            check(
                self.n_carry + self.n_xs + k,
                self.body_shape(p),
                "a parameter",
            )?;
        }
        let outs: Vec<Shape> = self.body.outputs().map(|(_, s)| s.clone()).collect();
        let mut r: Vec<Shape> = outs[..self.n_carry].to_vec();
        for (a, s) in self.acc.iter().zip(&outs[self.n_carry..]) {
            r.push(match a {
                Accumulate::Stack => {
                    let mut d = vec![self.steps];
                    d.extend_from_slice(s.dims());
                    Shape::new(&d)
                }
                _ => s.clone(),
            });
        }
        Ok(r)
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        if let Some(saved) = self.forward_scalar(inputs, outputs, save.then_some(None)) {
            return Ok(saved);
        }
        let mut ev = {
            let mut slot = self.spare.lock().unwrap_or_else(|p| p.into_inner());
            slot.take().unwrap_or_else(|| self.body.evaluator())
        };
        for o in outputs[self.n_carry..].iter_mut() {
            o.data_mut().fill(0.0);
        }
        let mut bin = self.body_inputs(inputs);
        for (c, &p) in self.carry_pos.iter().enumerate() {
            bin[p] = inputs[c].clone();
        }
        let mut checkpoints = Vec::new();
        let mut out = Vec::new();
        for t in 0..self.steps {
            if save && t % self.every == 0 {
                checkpoints.push(self.carry_pos.iter().map(|&p| bin[p].clone()).collect());
            }
            self.set_xs(&mut bin, inputs, t);
            if let Err(e) = ev.eval_into(&bin, &mut out) {
                *self.spare.lock().unwrap_or_else(|p| p.into_inner()) = Some(ev);
                return Err(self.inner(t, e));
            }
            self.advance(&mut bin, &mut out);
            for (k, y) in out[self.n_carry..].iter().enumerate() {
                self.accumulate(outputs, k, t, y);
            }
        }
        self.finish(outputs);
        for (o, &p) in outputs.iter_mut().zip(&self.carry_pos) {
            *o = std::mem::take(&mut bin[p]);
        }
        *self.spare.lock().unwrap_or_else(|p| p.into_inner()) = Some(ev);
        Ok(save.then(|| {
            Box::new(ScanSaved {
                checkpoints,
                evs: Mutex::new(Vec::new()),
            }) as Box<dyn std::any::Any + Send + Sync>
        }))
    }

    fn forward_linearize(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        varies: &[bool],
    ) -> Result<Saved, OpError> {
        if let Some(saved) = self.forward_scalar(inputs, outputs, Some(Some(varies))) {
            return Ok(saved);
        }
        self.forward(inputs, outputs, true)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        // Per-step inputs and parameters are read again by the recomputation.
        Uses {
            inputs: InputUse::All,
            outputs: false,
        }
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let inputs: Vec<&Tensor> = (0..args.n_inputs())
            .map(|i| args.input(i))
            .collect::<Result<_, _>>()?;
        if let (Some(fast), Ok(saved)) = (&self.fast, args.saved::<ScalarSaved>()) {
            return Ok(self.vjp_scalar(fast, &saved.parts.data, &inputs, cot, wanted));
        }
        let s = args.saved::<ScanSaved>()?;
        // Body inputs whose cotangents are needed: every carry, and the wanted others.
        let mut wrt = Vec::new();
        for (pos, r) in self.roles.iter().enumerate() {
            let need = match *r {
                BodyInput::Carry(_) => true,
                BodyInput::Step(j) => wanted[self.n_carry + j],
                BodyInput::Param(k) => wanted[self.n_carry + self.n_xs + k],
            };
            if need {
                wrt.push(pos);
            }
        }
        let of: Vec<usize> = (0..self.body.n_outputs()).collect();
        let mut cbar: Vec<Tensor> = cot[..self.n_carry].iter_mut().map(std::mem::take).collect();
        let ycot: Vec<Tensor> = cot[self.n_carry..]
            .iter_mut()
            .zip(&self.acc)
            .map(|(c, a)| {
                let mut c = std::mem::take(c);
                if *a == Accumulate::Mean {
                    c.scale(1.0 / self.steps as f64);
                }
                c
            })
            .collect();
        let mut xsbar: Vec<Option<Tensor>> = (0..self.n_xs)
            .map(|j| {
                wanted[self.n_carry + j]
                    .then(|| Tensor::zeros(inputs[self.n_carry + j].shape().clone()))
            })
            .collect();
        let mut pbar: Vec<Option<Tensor>> = (0..self.n_params)
            .map(|k| {
                let i = self.n_carry + self.n_xs + k;
                wanted[i].then(|| Tensor::zeros(inputs[i].shape().clone()))
            })
            .collect();
        let mut evs = s.evs.lock().unwrap_or_else(|p| p.into_inner());
        let seg_len = self.every.min(self.steps);
        while evs.len() < seg_len {
            evs.push(self.body.evaluator());
        }
        let mut bin = self.body_inputs(&inputs);
        let nseg = s.checkpoints.len();
        // Cotangents of the body outputs at one step, reused from step to step: the carries'
        // (cbar) and the per-step outputs' (filled from ycot).
        let mut w: Vec<Tensor> = std::mem::take(&mut cbar);
        for k in 0..self.acc.len() {
            let shape = self
                .body
                .outputs()
                .nth(self.n_carry + k)
                .map(|(_, s)| s.clone())
                .unwrap_or_default();
            w.push(Tensor::zeros(shape));
        }
        let mut out = Vec::new();
        for seg in (0..nseg).rev() {
            let t0 = seg * self.every;
            let t1 = (t0 + self.every).min(self.steps);
            for (c, &p) in self.carry_pos.iter().enumerate() {
                bin[p].clone_from(&s.checkpoints[seg][c]);
            }
            for t in t0..t1 {
                self.set_xs(&mut bin, &inputs, t);
                evs[t - t0]
                    .linearize_into(&bin, &wrt, &of, &mut out)
                    .map_err(|e| self.inner(t, e))?;
                self.advance(&mut bin, &mut out);
            }
            for t in (t0..t1).rev() {
                for (k, a) in self.acc.iter().enumerate() {
                    let dst = w[self.n_carry + k].data_mut();
                    let n = dst.len();
                    match a {
                        Accumulate::Stack => {
                            dst.copy_from_slice(&ycot[k].data()[t * n..(t + 1) * n])
                        }
                        _ => dst.copy_from_slice(ycot[k].data()),
                    }
                }
                let ev = &mut evs[t - t0];
                let g = ev.vjp(&w).map_err(|e| self.inner(t, e))?;
                for c in 0..self.n_carry {
                    w[c].data_mut().fill(0.0);
                }
                for (gi, &pos) in g.iter().zip(&wrt) {
                    match self.roles[pos] {
                        BodyInput::Carry(c) => w[c].data_mut().copy_from_slice(gi.data()),
                        BodyInput::Step(j) => {
                            if let Some(x) = xsbar[j].as_mut() {
                                let n = gi.numel();
                                x.data_mut()[t * n..(t + 1) * n]
                                    .iter_mut()
                                    .zip(gi.data())
                                    .for_each(|(a, b)| *a += b);
                            }
                        }
                        BodyInput::Param(k) => {
                            if let Some(p) = pbar[k].as_mut() {
                                p.add_assign(gi);
                            }
                        }
                    }
                }
                ev.recycle(g);
            }
        }
        w.truncate(self.n_carry);
        let cbar = w;
        let mut r = InputCotangents::new();
        for (c, t) in cbar.into_iter().enumerate() {
            r.push(wanted[c].then_some(t));
        }
        r.extend(xsbar);
        r.extend(pbar);
        Ok(r)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let inputs: Vec<&Tensor> = (0..args.n_inputs())
            .map(|i| args.input(i))
            .collect::<Result<_, _>>()?;
        let all: Vec<usize> = (0..self.roles.len()).collect();
        let of: Vec<usize> = (0..self.body.n_outputs()).collect();
        let mut ev = self.body.evaluator();
        let mut bin = self.body_inputs(&inputs);
        let mut carry: Vec<Tensor> = inputs[..self.n_carry]
            .iter()
            .map(|t| (*t).clone())
            .collect();
        let zeros = |i: usize| Tensor::zeros(inputs[i].shape().clone());
        let mut cdot: Vec<Tensor> = (0..self.n_carry)
            .map(|c| tan[c].cloned().unwrap_or_else(|| zeros(c)))
            .collect();
        let shapes = self.output_shapes(&inputs.iter().map(|t| t.shape()).collect::<Vec<_>>())?;
        let mut out_t: Vec<Tensor> = shapes.iter().map(|s| Tensor::zeros(s.clone())).collect();
        for t in 0..self.steps {
            self.set_step(&mut bin, carry, &inputs, t);
            let mut out = ev
                .linearize(&bin, &all, &of)
                .map_err(|e| self.inner(t, e))?;
            carry = self.take_carry(&mut out);
            let mut v: Vec<Tensor> = Vec::with_capacity(self.roles.len());
            for (pos, r) in self.roles.iter().enumerate() {
                v.push(match *r {
                    BodyInput::Carry(c) => std::mem::take(&mut cdot[c]),
                    BodyInput::Step(j) => match tan[self.n_carry + j] {
                        Some(x) => {
                            let s = self.body_shape(pos);
                            let n = s.numel();
                            Tensor::new(s, x.data()[t * n..(t + 1) * n].to_vec())?
                        }
                        None => Tensor::zeros(self.body_shape(pos)),
                    },
                    BodyInput::Param(k) => tan[self.n_carry + self.n_xs + k]
                        .cloned()
                        .unwrap_or_else(|| Tensor::zeros(self.body_shape(pos))),
                });
            }
            let mut d = ev.jvp(&v).map_err(|e| self.inner(t, e))?;
            for (k, y) in d.drain(self.n_carry..).enumerate() {
                self.accumulate(&mut out_t, k, t, &y);
            }
            cdot = d;
        }
        self.finish(&mut out_t);
        for (o, c) in out_t.iter_mut().zip(cdot) {
            *o = c;
        }
        Ok(out_t.into())
    }

    fn has_jvp(&self) -> bool {
        self.body.instrs.iter().all(|i| i.op.has_jvp())
    }

    fn foldable(&self) -> bool {
        true
    }
}
