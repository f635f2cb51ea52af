//! Compilation of a [`Graph`] into a [`Program`]: dead-code elimination, constant folding,
//! common-subexpression merging, and buffer planning. A program is immutable and is
//! evaluated many times (by an [`crate::Evaluator`]) without being rebuilt.
//!
//! Invariants: instructions are in topological order; program inputs are the first
//! values, in declaration order; no decision depends on hash-map iteration order.

use crate::error::{GraphError, Location};
use crate::graph::{Graph, NodeKind};
use crate::operator::Operator;
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::SmallVec;
use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

/// Which compile-time optimizations run (all on by default).
#[derive(Clone, Debug)]
pub struct CompileOptions {
    /// Remove nodes that no output depends on.
    pub eliminate_dead_code: bool,
    /// Evaluate nodes whose inputs are all constants.
    pub fold_constants: bool,
    /// Merge nodes with equal operator keys and equal inputs, and equal small constants.
    pub merge_common: bool,
    /// Fuse chains of elementwise instructions into kernels (`crate::ops::fused`).
    /// Forward values are unchanged bit for bit; derivatives agree to rounding. On by
    /// default; the environment variable `EEL_FUSE=0` turns it off for every program a
    /// process compiles with the default options.
    pub fuse: bool,
    /// The fewest elements per value of a fused *vector* kernel (scalar chains are always
    /// fused when `fuse` is on). Measured on a 2-core VM (`docs/performance.md`,
    /// "Fusion"), chunked kernels gain over separate instructions only when the values
    /// no longer fit in the second-level cache; below that their per-call bookkeeping
    /// costs more than it saves. Default 2^18.
    pub fuse_vectors_from: usize,
}

impl Default for CompileOptions {
    fn default() -> Self {
        CompileOptions {
            eliminate_dead_code: true,
            fold_constants: true,
            merge_common: true,
            fuse: std::env::var("EEL_FUSE").map_or(true, |v| v != "0"),
            fuse_vectors_from: std::env::var("EEL_FUSE_VECTORS_FROM")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(1 << 18),
        }
    }
}

/// What compilation did, for diagnostics and benchmarks.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CompileStats {
    /// Nodes in the graph.
    pub graph_nodes: usize,
    /// Nodes some output depends on.
    pub live_nodes: usize,
    /// Operator nodes evaluated at compile time.
    pub folded: usize,
    /// Operator nodes and constants merged into an equal earlier one.
    pub merged: usize,
    /// Instructions in the program (a fused kernel counts once).
    pub instructions: usize,
    /// Instructions that were fused into kernels.
    pub fused: usize,
    /// Buffers of the function-evaluation plan (after reuse).
    pub buffers: usize,
    /// Intermediate values that own a buffer slot before reuse.
    pub values: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Def {
    Input(usize),
    Const(usize),
    Instr(usize),
}

#[derive(Clone, Debug)]
pub(crate) struct PValue {
    pub(crate) shape: Shape,
    pub(crate) def: Def,
}

#[derive(Clone, Debug)]
pub(crate) struct Instr {
    pub(crate) op: Arc<dyn Operator>,
    pub(crate) inputs: SmallVec<[u32; 4]>,
    pub(crate) outputs: SmallVec<[u32; 2]>,
    pub(crate) location: Location,
    /// The kernel, when this instruction is a fused one (the same object as `op`).
    pub(crate) kernel: Option<Arc<crate::ops::fused::Fused>>,
}

/// Where each value lives during one evaluation: `buf_of[v]` is a buffer index, or
/// `NO_BUFFER` for constants. Values with disjoint lifetimes and equal sizes share.
#[derive(Clone, Debug)]
pub(crate) struct BufferPlan {
    pub(crate) buf_of: Vec<u32>,
    pub(crate) n_buffers: usize,
}

pub(crate) const NO_BUFFER: u32 = u32::MAX;

/// An operator's key and its (program) input values: equal keys compute equal results.
type CseKey = (String, SmallVec<[u32; 4]>);

/// A compiled, immutable program: instructions in topological order over planned buffers.
#[derive(Debug)]
pub struct Program {
    pub(crate) values: Vec<PValue>,
    pub(crate) consts: Vec<Arc<Tensor>>,
    pub(crate) instrs: Vec<Instr>,
    pub(crate) inputs: Vec<(String, u32)>,
    pub(crate) outputs: Vec<(String, u32)>,
    pub(crate) forward_plan: BufferPlan,
    stats: CompileStats,
}

impl Program {
    pub(crate) fn compile(g: &Graph, opts: &CompileOptions) -> Result<Arc<Program>, GraphError> {
        // Liveness: walk back from the outputs.
        let mut live = vec![!opts.eliminate_dead_code; g.nodes.len()];
        let mut stack: Vec<u32> = g
            .outputs
            .iter()
            .map(|(_, v)| g.values[v.index()].node)
            .collect();
        while let Some(n) = stack.pop() {
            if live[n as usize] {
                continue;
            }
            live[n as usize] = true;
            if let NodeKind::Op { inputs, .. } = &g.nodes[n as usize].kind {
                stack.extend(inputs.iter().map(|v| g.values[v.index()].node));
            }
        }

        let mut p = Program {
            values: Vec::new(),
            consts: Vec::new(),
            instrs: Vec::new(),
            inputs: Vec::new(),
            outputs: Vec::new(),
            forward_plan: BufferPlan {
                buf_of: Vec::new(),
                n_buffers: 0,
            },
            stats: CompileStats {
                graph_nodes: g.nodes.len(),
                live_nodes: live.iter().filter(|&&l| l).count(),
                ..CompileStats::default()
            },
        };
        let mut map: Vec<u32> = vec![NO_BUFFER; g.values.len()];
        for (pos, (name, v)) in g.inputs.iter().enumerate() {
            p.values.push(PValue {
                shape: g.values[v.index()].shape.clone(),
                def: Def::Input(pos),
            });
            map[v.index()] = p.values.len() as u32 - 1;
            p.inputs.push((name.clone(), p.values.len() as u32 - 1));
        }

        let mut const_keys: HashMap<(Shape, Vec<u64>), u32> = HashMap::new();
        let mut cse: HashMap<CseKey, SmallVec<[u32; 2]>> = HashMap::new();
        for (ni, node) in g.nodes.iter().enumerate() {
            if !live[ni] {
                continue;
            }
            match &node.kind {
                NodeKind::Input => {}
                NodeKind::Constant(t) => {
                    let pv = p.add_const(t.clone(), opts.merge_common, &mut const_keys);
                    map[node.outputs[0].index()] = pv;
                }
                NodeKind::Op { op, inputs } => {
                    let pins: SmallVec<[u32; 4]> = inputs.iter().map(|v| map[v.index()]).collect();
                    let all_const = pins
                        .iter()
                        .all(|&v| matches!(p.values[v as usize].def, Def::Const(_)));
                    if opts.fold_constants && all_const && op.foldable() {
                        let args: Vec<&Tensor> = pins
                            .iter()
                            .map(|&v| match p.values[v as usize].def {
                                Def::Const(c) => &*p.consts[c],
                                _ => unreachable!("checked all constant"),
                            })
                            .collect();
                        let fold_err = |source| GraphError::Fold {
                            source,
                            location: node.location.clone(),
                        };
                        let outs: Result<Vec<Tensor>, _> = node
                            .outputs
                            .iter()
                            .map(|v| Tensor::try_zeros(g.values[v.index()].shape.clone()))
                            .collect();
                        let mut outs = outs.map_err(fold_err)?;
                        op.forward(&args, &mut outs, false)
                            .map_err(|source| GraphError::Fold {
                                source,
                                location: node.location.clone(),
                            })?;
                        p.stats.folded += 1;
                        for (v, t) in node.outputs.iter().zip(outs) {
                            map[v.index()] =
                                p.add_const(Arc::new(t), opts.merge_common, &mut const_keys);
                        }
                        continue;
                    }
                    let key = if opts.merge_common {
                        op.cse_key().map(|k| (k, pins.clone()))
                    } else {
                        None
                    };
                    if let Some(prev) = key.as_ref().and_then(|k| cse.get(k)) {
                        for (v, &pv) in node.outputs.iter().zip(prev) {
                            map[v.index()] = pv;
                        }
                        p.stats.merged += 1;
                        continue;
                    }
                    let k = p.instrs.len();
                    let mut outs = SmallVec::new();
                    for v in &node.outputs {
                        p.values.push(PValue {
                            shape: g.values[v.index()].shape.clone(),
                            def: Def::Instr(k),
                        });
                        outs.push(p.values.len() as u32 - 1);
                        map[v.index()] = p.values.len() as u32 - 1;
                    }
                    if let Some(key) = key {
                        cse.insert(key, outs.clone());
                    }
                    p.instrs.push(Instr {
                        op: op.clone(),
                        inputs: pins,
                        outputs: outs,
                        location: node.location.clone(),
                        kernel: None,
                    });
                }
            }
        }
        p.outputs = g
            .outputs
            .iter()
            .map(|(n, v)| (n.clone(), map[v.index()]))
            .collect();
        if opts.fuse {
            p.stats.fused = crate::fuse::fuse(&mut p, opts.fuse_vectors_from);
        }
        p.forward_plan = p.plan_buffers(&vec![false; p.values.len()]);
        p.stats.instructions = p.instrs.len();
        p.stats.buffers = p.forward_plan.n_buffers;
        p.stats.values = p
            .values
            .iter()
            .filter(|v| !matches!(v.def, Def::Const(_)))
            .count();
        Ok(Arc::new(p))
    }

    fn add_const(
        &mut self,
        t: Arc<Tensor>,
        merge: bool,
        keys: &mut HashMap<(Shape, Vec<u64>), u32>,
    ) -> u32 {
        let key = (merge && t.numel() <= 64).then(|| {
            (
                t.shape().clone(),
                t.data().iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            )
        });
        if let Some(&pv) = key.as_ref().and_then(|k| keys.get(k)) {
            self.stats.merged += 1;
            return pv;
        }
        self.values.push(PValue {
            shape: t.shape().clone(),
            def: Def::Const(self.consts.len()),
        });
        self.consts.push(t);
        let pv = self.values.len() as u32 - 1;
        if let Some(k) = key {
            keys.insert(k, pv);
        }
        pv
    }

    /// Assigns buffers so that values whose lifetimes do not overlap share storage.
    /// `keep[v]` extends a value's lifetime to the end (for derivative sweeps).
    pub(crate) fn plan_buffers(&self, keep: &[bool]) -> BufferPlan {
        const FOREVER: usize = usize::MAX;
        let nv = self.values.len();
        let mut last_use: Vec<Option<usize>> = vec![None; nv];
        for (k, ins) in self.instrs.iter().enumerate() {
            for &v in &ins.inputs {
                last_use[v as usize] = Some(k);
            }
        }
        for &(_, v) in &self.outputs {
            last_use[v as usize] = Some(FOREVER);
        }
        for (v, &kept) in keep.iter().enumerate() {
            if kept {
                last_use[v] = Some(FOREVER);
            }
        }
        let mut buf_of = vec![NO_BUFFER; nv];
        let mut n_buffers = 0usize;
        let mut free: BTreeMap<usize, Vec<u32>> = BTreeMap::new();
        let mut alloc = |numel: usize, free: &mut BTreeMap<usize, Vec<u32>>| -> u32 {
            if let Some(b) = free.get_mut(&numel).and_then(|l| l.pop()) {
                return b;
            }
            n_buffers += 1;
            n_buffers as u32 - 1
        };
        for &(_, v) in &self.inputs {
            buf_of[v as usize] = alloc(self.values[v as usize].shape.numel(), &mut free);
        }
        for (k, ins) in self.instrs.iter().enumerate() {
            for &o in &ins.outputs {
                buf_of[o as usize] = alloc(self.values[o as usize].shape.numel(), &mut free);
            }
            for (j, &v) in ins.inputs.iter().enumerate() {
                let vi = v as usize;
                let first = !ins.inputs[..j].contains(&v);
                if first && last_use[vi] == Some(k) && matches!(self.values[vi].def, Def::Instr(_))
                {
                    free.entry(self.values[vi].shape.numel())
                        .or_default()
                        .push(buf_of[vi]);
                }
            }
            for &o in &ins.outputs {
                if last_use[o as usize].is_none() {
                    free.entry(self.values[o as usize].shape.numel())
                        .or_default()
                        .push(buf_of[o as usize]);
                }
            }
        }
        BufferPlan { buf_of, n_buffers }
    }

    /// What compilation did.
    pub fn stats(&self) -> &CompileStats {
        &self.stats
    }

    /// Input names and shapes, in positional order.
    pub fn inputs(&self) -> impl Iterator<Item = (&str, &Shape)> {
        self.inputs
            .iter()
            .map(|(n, v)| (n.as_str(), &self.values[*v as usize].shape))
    }

    /// Output names and shapes, in declaration order.
    pub fn outputs(&self) -> impl Iterator<Item = (&str, &Shape)> {
        self.outputs
            .iter()
            .map(|(n, v)| (n.as_str(), &self.values[*v as usize].shape))
    }

    /// Position of the input called `name`.
    pub fn input_index(&self, name: &str) -> Option<usize> {
        self.inputs.iter().position(|(n, _)| n == name)
    }

    /// Position of the output called `name`.
    pub fn output_index(&self, name: &str) -> Option<usize> {
        self.outputs.iter().position(|(n, _)| n == name)
    }

    /// Number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.inputs.len()
    }

    /// Number of outputs.
    pub fn n_outputs(&self) -> usize {
        self.outputs.len()
    }

    /// Operator names of the instructions, in execution order; a fused kernel lists the
    /// operators it fused, in order (see [`Program::kernel_sizes`]).
    pub fn instruction_names(&self) -> Vec<&str> {
        let mut names = Vec::with_capacity(self.instrs.len());
        for i in &self.instrs {
            match &i.kernel {
                Some(k) => names.extend(k.member_names()),
                None => names.push(i.op.name()),
            }
        }
        names
    }

    /// The number of steps of each fused kernel, in execution order (empty when nothing
    /// was fused): one per operator, except the pairs that become one step (`Affine`, a
    /// product with a constant and a sum with one in a scalar kernel; `SqDiff`, the square
    /// of a difference in a vector kernel).
    pub fn kernel_sizes(&self) -> Vec<usize> {
        self.instrs
            .iter()
            .filter_map(|i| i.kernel.as_ref().map(|k| k.len()))
            .collect()
    }

    /// A fresh evaluator (workspace) for this program.
    pub fn evaluator(self: &Arc<Self>) -> crate::eval::Evaluator {
        crate::eval::Evaluator::new(self.clone())
    }
}
