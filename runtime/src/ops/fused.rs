//! Fused elementwise kernels: one instruction that evaluates a chain of elementwise
//! operators (and optionally full sums of them) in one loop, forward and in both
//! derivative sweeps. The compiler's fusion pass (`crate::fuse`) builds them; users never
//! write one.
//!
//! A kernel is a small register program in static single assignment: ids `0..n_in` are
//! the kernel's *loads*, id `n_in + s` is the result of step `s`, and each step applies one
//! [`ScalarOp`] to one or two earlier ids. A load reads one of the instruction's inputs,
//! whole or — for a slice or reshape that the fusion pass folded into the kernel
//! ([`Operator::flat_view`]) — the contiguous range of it that the view selects, so
//! `x[1:] - x[:-1]` reads `x` twice at two offsets and its reverse sweep adds both
//! cotangents into one buffer for `x`. Two executions:
//!
//! - **Scalar kernels** (every value has one element — the chains of `let`s a model of
//!   scalars compiles to, and `scan` bodies over scalars) run as a register machine over
//!   one `f64` per id: no tensor, no buffer and no dynamic dispatch per node. A
//!   linearizing forward pass keeps each step's partial derivatives, so the sweeps are
//!   multiply-adds; a reverse sweep stores each operand's first contribution instead of
//!   adding it to a zeroed register. One-element compile-time constants of products,
//!   sums and differences are carried in the steps (`MulK`, `AddK`, `KSub`, and
//!   `Affine` for `a k + c`, a product read only by a sum: the same two roundings).
//! - **Vector kernels** (every value has the kernel's shape; inputs may also be one-element
//!   operands, broadcast) run over chunks of [`LANES`] elements that stay in the first-level
//!   cache, so a chain of `k` operators reads and writes memory once instead of `k` times.
//!   The square of a difference that nothing else reads, `(a - b)^2`, is one step
//!   (`SqDiff`: one pass over the chunk instead of two, the same roundings; its reverse
//!   writes the difference's adjoint `2 g (a - b)` and passes it on as a difference).
//!   A linearizing pass keeps every chunk's registers (up to 2^24 values; a
//!   larger kernel keeps its inputs and the sweeps recompute each chunk). A kernel whose
//!   outputs are all full sums — an objective `sum(f(x))` — computes the sums' gradients
//!   in its linearizing pass instead, each chunk swept backwards while it is still in
//!   the cache ([`Operator::forward_linearize`]); the reverse sweep then scales them by the
//!   sums' cotangents, and nothing else is kept.
//!
//! A vector kernel of more than one block of `SUM_BLOCK` (16384) elements, run on a
//! thread of a rayon pool of several threads, splits its chunk loops into one part per
//! block, which the pool's threads take (forward, linearizing and reverse; the
//! forward-mode sweep stays on one thread). The results are the same bits on any number of threads: a full sum adds
//! each block on its own and the blocks in order (`LaneSum` in `reduce.rs`), a broadcast
//! operand's cotangent is summed block by block and the block sums added in order, and a
//! part stores and adds only in its own range of each input's cotangent (from its first
//! element of the writer load's range), keeping what it adds below that range — a view
//! at a smaller offset reaching into the part before — for a merge in the order one
//! thread would have added it. Outside a rayon pool a kernel runs on the calling thread
//! alone (`eelc` runs its commands on the global pool's threads).
//!
//! In a reverse sweep an adjoint that is one number in every lane — a full sum's
//! cotangent, and what additions, subtractions and products by a broadcast operand pass
//! on from it — stays one number until a step needs its lanes.
//!
//! Each step's value and derivative are the formulas of its operator (`unary.rs`,
//! `binary.rs`, the full `sum` of `reduce.rs`), so the forward results are identical bit
//! for bit to the unfused program's. The derivatives agree to rounding: a value used by
//! several steps and by other instructions sums its cotangent contributions in a different
//! association, a broadcast operand's cotangent is summed chunk by chunk, and a
//! precomputed gradient is scaled by the cotangent after the sweep rather than before
//! (`docs/performance.md`, "Fusion"; `CompileOptions::fuse` switches fusion off).

use crate::error::{Location, OpError};
use crate::operator::{DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses};
use crate::ops::binary::{Binary, BinaryKind};
use crate::ops::reduce::{LaneSum, SUM_BLOCK};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::SmallVec;
use std::sync::{Arc, Mutex};

/// Elements per chunk of a vector kernel: the registers of a chunk of a kernel of a few
/// dozen steps stay in the first-level cache.
pub const LANES: usize = 256;

/// The scalar function of an elementwise operator (or a full sum), as a fused kernel
/// evaluates it. Operators that are such a function declare it with
/// [`Operator::fusable`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScalarOp {
    /// -x
    Neg,
    /// sin x
    Sin,
    /// cos x
    Cos,
    /// tan x
    Tan,
    /// asin x
    Asin,
    /// acos x
    Acos,
    /// atan x
    Atan,
    /// sinh x
    Sinh,
    /// cosh x
    Cosh,
    /// tanh x
    Tanh,
    /// exp x
    Exp,
    /// ln x
    Log,
    /// sqrt x
    Sqrt,
    /// |x|
    Abs,
    /// x^2
    Square,
    /// sqrt(x^2 + eps^2)
    SmoothAbs(f64),
    /// a + b
    Add,
    /// a - b
    Sub,
    /// a * b
    Mul,
    /// a / b
    Div,
    /// a ^ b
    Pow,
    /// atan2(a, b)
    Atan2,
    /// min(a, b)
    Min,
    /// max(a, b)
    Max,
    /// smooth minimum with sharpness k
    SmoothMin(f64),
    /// smooth maximum with sharpness k
    SmoothMax(f64),
    /// The sum of all elements of the operand (one-element result).
    Sum,
    /// a * k, k a compile-time constant (the fusion pass's form of a product with a
    /// constant in a scalar kernel).
    MulK(f64),
    /// a + k, k a compile-time constant (also `a - c` as `a + (-c)`, the same number in
    /// IEEE arithmetic).
    AddK(f64),
    /// k - a, k a compile-time constant.
    KSub(f64),
    /// a * k + c: a product with a constant whose only reader adds a constant, in one
    /// step (two roundings, as the two operators round).
    Affine(f64, f64),
    /// (a - b)^2: a difference whose only reader squares it, in one step of a vector
    /// kernel (the same two roundings; the reverse sweep writes `2 g (a - b)` as the
    /// difference's adjoint and passes it on as the difference would).
    SqDiff,
}

impl ScalarOp {
    /// Whether the function takes two operands.
    pub fn is_binary(self) -> bool {
        use ScalarOp::*;
        matches!(
            self,
            Add | Sub | Mul | Div | Pow | Atan2 | Min | Max | SmoothMin(_) | SmoothMax(_) | SqDiff
        )
    }

    fn binary(self) -> Binary {
        use ScalarOp::*;
        let (kind, k) = match self {
            Add => (BinaryKind::Add, 0.0),
            Sub => (BinaryKind::Sub, 0.0),
            Mul => (BinaryKind::Mul, 0.0),
            Div => (BinaryKind::Div, 0.0),
            Pow => (BinaryKind::Pow, 0.0),
            Atan2 => (BinaryKind::Atan2, 0.0),
            Min => (BinaryKind::Min, 0.0),
            Max => (BinaryKind::Max, 0.0),
            SmoothMin(k) => (BinaryKind::SmoothMin, k),
            SmoothMax(k) => (BinaryKind::SmoothMax, k),
            _ => (BinaryKind::Add, 0.0),
        };
        Binary::new(kind, k)
    }

    /// The value at (a, b) (b is ignored by unary functions; a sum of one element is
    /// that element).
    #[inline(always)]
    fn value(self, a: f64, b: f64) -> f64 {
        use ScalarOp::*;
        match self {
            Neg => -a,
            Sin => a.sin(),
            Cos => a.cos(),
            Tan => a.tan(),
            Asin => a.asin(),
            Acos => a.acos(),
            Atan => a.atan(),
            Sinh => a.sinh(),
            Cosh => a.cosh(),
            Tanh => a.tanh(),
            Exp => a.exp(),
            Log => a.ln(),
            Sqrt => a.sqrt(),
            Abs => a.abs(),
            Square => a * a,
            SmoothAbs(eps) => (a * a + eps * eps).sqrt(),
            Add => a + b,
            Sub => a - b,
            Mul => a * b,
            Div => a / b,
            Sum => -0.0 + a,
            MulK(k) => a * k,
            AddK(k) => a + k,
            KSub(k) => k - a,
            Affine(k, c) => a * k + c,
            SqDiff => {
                let d = a - b;
                d * d
            }
            op => op.binary().value(a, b),
        }
    }

    /// `g * f'(x)` for a unary function with y = f(x) (the formulas of `unary.rs`).
    #[inline(always)]
    fn unary_times(self, x: f64, y: f64, g: f64) -> f64 {
        use ScalarOp::*;
        match self {
            Neg => -g,
            Tan => g * (1.0 + y * y),
            Tanh => g * (1.0 - y * y),
            Exp => g * y,
            Sqrt => g * 0.5 / y,
            SmoothAbs(_) => g * (x / y),
            Sin => g * x.cos(),
            Cos => -g * x.sin(),
            Asin => g / (1.0 - x * x).sqrt(),
            Acos => -g / (1.0 - x * x).sqrt(),
            Atan => g / (1.0 + x * x),
            Sinh => g * x.cosh(),
            Cosh => g * x.sinh(),
            Log => g / x,
            Abs => {
                if x > 0.0 {
                    g
                } else if x < 0.0 {
                    -g
                } else {
                    0.0
                }
            }
            Square => 2.0 * g * x,
            MulK(k) | Affine(k, _) => g * k,
            KSub(_) => -g,
            _ => g,
        }
    }

    /// The partial derivatives `(dy/da, dy/db)` at (a, b), y = f(a, b) (`dy/db` is 0 for
    /// a unary function). The partials are the derivative formulas above with a unit
    /// cotangent, so a sweep that multiplies them by its cotangents agrees with those
    /// formulas to rounding. `varies` says whether each operand carries derivatives; it
    /// is asked only where a partial is costly (`pow`'s), and an unwanted one is 0 —
    /// the others are computed whether wanted or not, and no sweep reads them then.
    #[inline(always)]
    fn partials(self, a: f64, b: f64, y: f64, varies: impl Fn() -> (bool, bool)) -> (f64, f64) {
        use ScalarOp::*;
        match self {
            Add => (1.0, 1.0),
            Sub => (1.0, -1.0),
            SqDiff => {
                let t = 2.0 * (a - b);
                (t, -t)
            }
            Mul => (b, a),
            Div => (1.0 / b, -y / b),
            Pow => {
                let (va, vb) = varies();
                (
                    if va && b != 0.0 {
                        b * a.powf(b - 1.0)
                    } else {
                        0.0
                    },
                    if vb && y != 0.0 { y * a.ln() } else { 0.0 },
                )
            }
            op if op.is_binary() => op.binary().partials(a, b, y),
            op => (op.unary_times(a, y, 1.0), 0.0),
        }
    }

    /// The cotangents `(g dy/da, g dy/db)` of a binary function (the formulas of
    /// `binary.rs`); `b_scalar`: b is a one-element operand (the scalar-divisor form).
    #[inline(always)]
    fn binary_vjp(self, a: f64, b: f64, y: f64, g: f64, b_scalar: bool) -> (f64, f64) {
        use ScalarOp::*;
        match self {
            Add => (g, g),
            Sub => (g, -g),
            SqDiff => {
                let t = 2.0 * g * (a - b);
                (t, -t)
            }
            Mul => (g * b, g * a),
            Div if b_scalar => (g * (1.0 / b), -(g * y) / b),
            Div => (g / b, -(g * y / b)),
            Pow => (
                if b != 0.0 {
                    g * b * a.powf(b - 1.0)
                } else {
                    0.0
                },
                if y != 0.0 { g * y * a.ln() } else { 0.0 },
            ),
            op => {
                let (da, db) = op.binary().partials(a, b, y);
                (g * da, g * db)
            }
        }
    }

    /// The tangent of a binary function given the operands' tangents (`None`: constant).
    #[inline(always)]
    fn binary_jvp(self, a: f64, b: f64, y: f64, ta: Option<f64>, tb: Option<f64>) -> f64 {
        use ScalarOp::*;
        match self {
            Add => ta.unwrap_or(0.0) + tb.unwrap_or(0.0),
            Sub => ta.unwrap_or(0.0) + -tb.unwrap_or(0.0),
            SqDiff => 2.0 * (ta.unwrap_or(0.0) + -tb.unwrap_or(0.0)) * (a - b),
            Mul => {
                let mut v = 0.0;
                if let Some(t) = ta {
                    v += t * b;
                }
                if let Some(t) = tb {
                    v += a * t;
                }
                v
            }
            Div => {
                let mut v = ta.unwrap_or(0.0);
                if let Some(t) = tb {
                    v -= y * t;
                }
                v / b
            }
            op => {
                let (da, db) = op.binary().partials(a, b, y);
                let mut v = 0.0;
                if let Some(t) = ta {
                    v += da * t;
                }
                if let Some(t) = tb {
                    v += db * t;
                }
                v
            }
        }
    }
}

/// One step of a kernel: `op` applied to ids `a` and `b` (`b == a` for unary functions).
#[derive(Clone, Debug)]
pub(crate) struct Step {
    pub(crate) op: ScalarOp,
    pub(crate) a: u32,
    pub(crate) b: u32,
}

/// A fused chain of elementwise operators (see the module docs).
#[derive(Debug)]
pub struct Fused {
    /// Number of loads.
    n_in: usize,
    /// The instruction input each load reads, and the offset of its first element.
    loads: Vec<(u32, usize)>,
    /// Per instruction input: the load whose adjoint lanes are *stored* into the
    /// input's cotangent (chunk by chunk, at its offset) — the full-size load of highest
    /// offset when every load of the input is full-size; the others add to elements it
    /// has already written. `None`: everything accumulates into zeros.
    writer: Vec<Option<u32>>,
    /// The loads in the order their adjoints are emitted: writers first.
    emit_order: Vec<u32>,
    steps: Vec<Step>,
    /// The ids the kernel returns, in output order.
    outputs: Vec<u32>,
    out_shapes: Vec<Shape>,
    /// Elements per value (1 for a scalar kernel).
    numel: usize,
    /// Load `j` is a one-element operand of a vector kernel (broadcast).
    scalar_in: Vec<bool>,
    /// Operator name and source label of each fused operator (for non-finite tracing), in
    /// order; step `s`'s are `members[step_member[s]..step_member[s + 1]]` (two for an
    /// `Affine` step).
    members: Vec<(String, Location)>,
    step_member: Vec<u32>,
    /// Spare register files and flag vectors, reused across calls (a kernel may run on
    /// several threads).
    spare: Spares<f64>,
    spare_flags: Spares<bool>,
    /// The masks of the last reverse sweep, for the next one with the same request.
    masks: Mutex<Option<Arc<Masks>>>,
}

/// The masks of a reverse sweep for one request: which loads vary and which outputs are
/// seeded (the key), which ids carry derivatives and which steps the sweep visits.
#[derive(Debug)]
struct Masks {
    wanted: Vec<bool>,
    seeded: Vec<bool>,
    varies: Vec<bool>,
    live: Vec<bool>,
    /// Per step, which of its contributions a scalar reverse sweep stores rather than
    /// adds ([`Fused::firsts`]).
    first: Vec<u8>,
}

/// Spare buffers of one element type, shared by the threads that run a kernel.
type Spares<T> = Arc<Mutex<Vec<Vec<T>>>>;

/// A buffer on loan from a kernel's spares, returned when dropped (a linearizing pass
/// keeps a register file as its saved state). Reusing them keeps large kernels from
/// asking the allocator for fresh pages on every call.
pub(crate) struct Loan<T> {
    pub(crate) data: Vec<T>,
    home: Spares<T>,
}

/// A register file.
pub(crate) type Regs = Loan<f64>;

/// What a linearizing pass of a scalar kernel keeps: the partial derivatives of every
/// step with respect to its two operands (`2 s`, `2 s + 1`; zero where an operand does
/// not vary), so the sweeps are multiply-adds and no derivative formula is evaluated
/// on their serial chain.
struct Partials(Regs);

/// The registers of every chunk of a vector kernel, kept by a linearizing pass so that
/// the reverse sweep does not recompute them.
struct Chunks(Regs);

/// Working storage of a vector kernel's reverse sweep: the adjoint lanes of every id,
/// which of them hold a contribution in the current chunk (the first is stored, later
/// ones added; an id with none has a zero cotangent), and scratch lanes for broadcast
/// operands.
struct Sweep {
    adj: Regs,
    state: Vec<Adj>,
    tmp_a: Vec<f64>,
    tmp_b: Vec<f64>,
    tmp_g: Vec<f64>,
}

/// What an id's adjoint is in the chunk being swept.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Adj {
    /// No contribution yet: zero.
    Zero,
    /// Its adjoint lanes.
    Lanes,
    /// The same number in every lane, not written out (the cotangent of a full sum, and
    /// what sums and differences pass on from it).
    Const(f64),
    /// The adjoint lanes of the later id `src`, negated when `neg`: what a sum or a
    /// difference (or a negation) passes on to an operand that has no other contribution
    /// yet, not copied. `src` is a step swept before, whose lanes are final.
    Alias(u32, bool),
}

impl Sweep {
    /// Adds `c` to every lane of `id`'s adjoint, where `base > id` is an id later than
    /// every alias source.
    fn add_const(&mut self, base: usize, id: usize, c: f64, w: usize, len: usize) {
        let (lo, hi) = self.adj.data.split_at_mut(base * w);
        add_const(&mut self.state, lo, hi, base, id, c, w, len);
    }
}

/// What a linearizing pass of a kernel whose outputs are all full sums keeps:
/// `grads[k][a]`, the gradient of output `k` with respect to input `a` (for the varying
/// inputs). The last sweep may move a gradient out (`None` then).
struct Precomputed {
    grads: Vec<Vec<Option<GradSlot>>>,
}

/// One precomputed gradient, until the last sweep moves it out.
type GradSlot = Mutex<Option<Regs>>;

/// The error of a derivative asked for after the last sweep moved a precomputed
/// gradient out (the evaluator drops the linearization then, so it is not expected).
fn moved_out() -> OpError {
    OpError::NotRetained {
        op: "fused".into(),
        what: "the precomputed gradient (moved out by the last sweep)".into(),
    }
}

/// Where one part of a vector kernel's reverse sweep (a range of whole blocks, run on
/// its own thread) puts the inputs' cotangents.
struct PartDst<'a> {
    /// Per input: the part's own range of its cotangent, `(first index, elements)`
    /// (`None`: not wanted).
    own: SmallVec<[Own<'a>; 8]>,
    /// What the part adds after it.
    out: PartOut,
}

/// A part's own range of one input's cotangent: `(first index, elements)`.
type Own<'a> = Option<(usize, &'a mut [f64])>;

/// A part's piece of a buffer (`None`: nothing to write there).
type Piece<'a> = Option<&'a mut [f64]>;

/// What a part of a reverse sweep leaves for the merge ([`Fused::merge_parts`]).
#[derive(Default)]
struct PartOut {
    /// Additions below an input's own range (into an earlier part's), in the order made:
    /// `(input, first index, values)`.
    stash: Vec<(u32, usize, Vec<f64>)>,
    /// Per block, per load: a broadcast load's cotangent, summed over the block.
    bsums: Vec<SmallVec<[f64; 8]>>,
}

/// `s` cut at `starts` (non-decreasing, the first 0): piece `p` is
/// `[starts[p], starts[p + 1])`, the last to the end.
fn cut<'a>(mut s: &'a mut [f64], starts: &[usize]) -> Vec<&'a mut [f64]> {
    let mut out = Vec::with_capacity(starts.len());
    let total = s.len();
    for p in 0..starts.len() {
        let end = starts.get(p + 1).copied().unwrap_or(total).min(total);
        let (a, b) = std::mem::take(&mut s).split_at_mut(end - starts[p].min(end));
        out.push(a);
        s = b;
    }
    out
}

/// Chunk loops run in several parts so far, in this process.
static SPLIT_LOOPS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// How many of the vector kernels' chunk loops ran in several parts on a rayon pool's
/// threads so far, in this process (for tests and benchmarks that want to know whether
/// the split happened).
pub fn split_loops() -> u64 {
    SPLIT_LOOPS.load(std::sync::atomic::Ordering::Relaxed)
}

/// Runs `f` on every item, on the worker threads when there are several.
fn on_parts<T: Send, R: Send>(items: Vec<T>, f: impl Fn(T) -> R + Sync + Send) -> Vec<R> {
    use rayon::prelude::*;
    if items.len() < 2 {
        items.into_iter().map(f).collect()
    } else {
        SPLIT_LOOPS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        items.into_par_iter().map(f).collect()
    }
}

/// A vector kernel keeps its chunks' registers while they take at most this many values
/// (128 MB); a larger one recomputes each chunk in the reverse sweep.
const KEEP_LIMIT: usize = 1 << 24;

impl<T> Drop for Loan<T> {
    fn drop(&mut self) {
        // A buffer moved out leaves nothing worth keeping.
        if self.data.capacity() == 0 {
            return;
        }
        if let Ok(mut s) = self.home.lock()
            && s.len() < 8
        {
            s.push(std::mem::take(&mut self.data));
        }
    }
}

/// A buffer of `n` elements from `spares`: all `T::default()` with `zeroed`, otherwise
/// with unspecified contents (for buffers whose every element is written before it is
/// read).
fn loan<T: Clone + Default + Send>(spares: &Spares<T>, n: usize, zeroed: bool) -> Loan<T> {
    let mut data = spares
        .lock()
        .ok()
        .and_then(|mut s| s.pop())
        .unwrap_or_default();
    if zeroed {
        data.clear();
    }
    if data.len() >= n {
        data.truncate(n);
    } else if n - data.len() >= 2 * SUM_BLOCK
        && rayon::current_thread_index().is_some()
        && rayon::current_num_threads() > 1
    {
        // A large fresh buffer is zeroed by the pool's threads (each then has its share
        // in its own cache, where the kernel's parts mostly write it again).
        use rayon::prelude::*;
        let m = n - data.len();
        data.par_extend(rayon::iter::repeat_n(T::default(), m));
    } else {
        data.resize(n, T::default());
    }
    Loan {
        data,
        home: spares.clone(),
    }
}

/// An operand lane of a vector kernel: a chunk of a value, or a broadcast scalar.
#[derive(Clone, Copy)]
enum Lane<'a> {
    S(&'a [f64]),
    C(f64),
}

impl<'a> Lane<'a> {
    #[inline(always)]
    fn at(&self, i: usize) -> f64 {
        match *self {
            Lane::S(s) => s[i],
            Lane::C(c) => c,
        }
    }

    /// The lane as a slice: a broadcast scalar is written into `tmp`.
    #[inline]
    fn slice<'b>(self, tmp: &'b mut [f64]) -> &'b [f64]
    where
        'a: 'b,
    {
        match self {
            Lane::S(s) => s,
            Lane::C(c) => {
                tmp.fill(c);
                tmp
            }
        }
    }
}

impl Fused {
    /// A kernel whose load `j` reads `loads[j] = (input, offset)` (`arg_numel`: the
    /// element count of each instruction input); `numel` elements per value;
    /// `scalar_in[j]`: load `j` has one element (broadcast) in a vector kernel. A scalar
    /// kernel's loads are its inputs, in order.
    pub(crate) fn new(
        loads: Vec<(u32, usize)>,
        arg_numel: &[usize],
        steps: Vec<Step>,
        outputs: Vec<u32>,
        out_shapes: Vec<Shape>,
        numel: usize,
        scalar_in: Vec<bool>,
        members: Vec<Vec<(String, Location)>>,
    ) -> Self {
        let n_in = loads.len();
        let mut step_member = Vec::with_capacity(members.len() + 1);
        step_member.push(0);
        for m in &members {
            step_member.push(step_member[step_member.len() - 1] + m.len() as u32);
        }
        let members: Vec<(String, Location)> = members.into_iter().flatten().collect();
        let n_args = arg_numel.len();
        let mut writer: Vec<Option<u32>> = vec![None; n_args];
        let mut broadcast = vec![false; n_args];
        for (j, &(a, off)) in loads.iter().enumerate() {
            let a = a as usize;
            if scalar_in[j] || numel == 1 {
                broadcast[a] = true;
            } else if writer[a].is_none_or(|w| loads[w as usize].1 < off) {
                writer[a] = Some(j as u32);
            }
        }
        for (a, w) in writer.iter_mut().enumerate() {
            if broadcast[a] {
                *w = None;
            }
        }
        let is_writer = |j: u32| writer[loads[j as usize].0 as usize] == Some(j);
        let emit_order: Vec<u32> = (0..n_in as u32)
            .filter(|&j| is_writer(j))
            .chain((0..n_in as u32).filter(|&j| !is_writer(j)))
            .collect();
        Fused {
            n_in,
            loads,
            writer,
            emit_order,
            steps,
            outputs,
            out_shapes,
            numel,
            scalar_in,
            members,
            step_member,
            spare: Arc::default(),
            spare_flags: Arc::default(),
            masks: Mutex::new(None),
        }
    }

    /// The operator names of the fused steps, in order.
    pub fn member_names(&self) -> impl Iterator<Item = &str> {
        self.members.iter().map(|(n, _)| n.as_str())
    }

    /// Number of fused steps.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Whether the kernel has no steps (never true of a compiled kernel).
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Zeroed registers.
    fn regs(&self, n: usize) -> Regs {
        loan(&self.spare, n, true)
    }

    /// Registers with unspecified contents (every lane is written before it is read).
    pub(crate) fn scratch(&self, n: usize) -> Regs {
        loan(&self.spare, n, false)
    }

    fn scalar(&self) -> bool {
        self.numel == 1
    }

    fn n_ids(&self) -> usize {
        self.n_in + self.steps.len()
    }

    /// The non-finite error of scalar step `s` whose operand is `x` and value `y`: an
    /// `Affine` step names its product when the product is what overflowed, else its sum.
    fn scalar_nonfinite(&self, s: usize, x: f64, y: f64) -> OpError {
        match self.steps[s].op {
            ScalarOp::Affine(k, _) if !(x * k).is_finite() => self.nonfinite(s, 0, 0, x * k),
            ScalarOp::Affine(..) => self.nonfinite(s, 1, 0, y),
            _ => self.nonfinite(s, 0, 0, y),
        }
    }

    /// The non-finite error of member `m` of step `s` (the second of a merged pair is
    /// `m = 1`) at element `index`.
    fn nonfinite(&self, s: usize, m: usize, index: usize, value: f64) -> OpError {
        let (op, location) = self.members[self.step_member[s] as usize + m].clone();
        OpError::NonFinite {
            op,
            location,
            index,
            value,
        }
    }

    /// Whether every value has one element (the register machine).
    pub(crate) fn is_scalar(&self) -> bool {
        self.scalar()
    }

    /// Whether some load is not simply instruction input `j` as load `j`.
    pub(crate) fn has_views(&self) -> bool {
        self.loads
            .iter()
            .enumerate()
            .any(|(j, &(a, off))| a as usize != j || off != 0)
            || self.loads.len() != self.n_args()
    }

    /// The elements each load reads, given the data of each instruction input (a
    /// broadcast load: one element).
    fn load_slices<'a>(&self, data: &[&'a [f64]]) -> SmallVec<[&'a [f64]; 8]> {
        self.loads
            .iter()
            .zip(&self.scalar_in)
            .map(|(&(a, off), &sc)| {
                let d = data[a as usize];
                let len = if sc || self.scalar() { 1 } else { self.numel };
                &d[off..off + len]
            })
            .collect()
    }

    /// The per-load flags of per-input flags.
    fn per_load(&self, per_input: &[bool]) -> SmallVec<[bool; 8]> {
        self.loads
            .iter()
            .map(|&(a, _)| per_input[a as usize])
            .collect()
    }

    /// Number of registers of a scalar kernel: inputs, then one per step.
    pub(crate) fn n_registers(&self) -> usize {
        self.n_ids()
    }

    /// The steps of the kernel (ids as in the module docs).
    pub(crate) fn steps(&self) -> &[Step] {
        &self.steps
    }

    /// Number of loads (the first ids).
    pub(crate) fn n_loads(&self) -> usize {
        self.n_in
    }

    /// The fused operators (name, location) of step `s`.
    pub(crate) fn step_members(&self, s: usize) -> Vec<(String, Location)> {
        let (a, b) = (self.step_member[s], self.step_member[s + 1]);
        self.members[a as usize..b as usize].to_vec()
    }

    /// The register of each output.
    pub(crate) fn output_ids(&self) -> &[u32] {
        &self.outputs
    }

    /// Scalar kernel without tracing: fills `r[n_in..]` from `r[..n_in]`.
    #[inline]
    pub(crate) fn run_scalar(&self, r: &mut [f64]) {
        let n_in = self.n_in;
        for (s, st) in self.steps.iter().enumerate() {
            r[n_in + s] = st.op.value(r[st.a as usize], r[st.b as usize]);
        }
    }

    /// The masks of a reverse sweep of a scalar kernel whose outputs all receive
    /// cotangents: (varying ids, live ids, first contributions).
    pub(crate) fn sweep_masks(&self, wanted: &[bool]) -> (Vec<bool>, Vec<bool>, Vec<u8>) {
        let varies = std::mem::take(&mut self.varying(wanted).data);
        let seeded = vec![true; self.outputs.len()];
        let live = std::mem::take(&mut self.live(&varies, &seeded).data);
        let first = self.firsts(&live);
        (varies, live, first)
    }

    /// Scalar kernel, linearizing: fills `r[n_in..]` from `r[..n_in]` as
    /// [`Fused::run_scalar`] does and writes every step's partials into `p` (two per step,
    /// see [`Partials`]) for the ids flagged in `varies`.
    #[inline]
    pub(crate) fn scalar_linearize(
        &self,
        r: &mut [f64],
        p: &mut [f64],
        varies: &[bool],
        trace: bool,
    ) -> Result<(), OpError> {
        let n_in = self.n_in;
        for ((s, st), d) in self.steps.iter().enumerate().zip(p.chunks_exact_mut(2)) {
            let (a, b) = (st.a as usize, st.b as usize);
            let (x, z) = (r[a], r[b]);
            // The value first, on its own: the serial chain from step to step is then
            // the same as the plain forward pass's; the partials are off it.
            let y = st.op.value(x, z);
            r[n_in + s] = y;
            let (da, db) = st.op.partials(x, z, y, || (varies[a], varies[b]));
            d[0] = da;
            d[1] = db;
            if trace && !y.is_finite() {
                return Err(self.scalar_nonfinite(s, x, y));
            }
        }
        Ok(())
    }

    /// The reverse sweep of a scalar kernel over the partials `p` of a linearizing pass:
    /// `g` holds the output cotangents on entry (loads and outputs zeroed, then seeded;
    /// the other ids' contents do not matter) and the inputs' on return (in
    /// `g[..n_in]`). Steps not flagged in `live` are skipped; `first` says which
    /// contributions are stored ([`Fused::firsts`]). An id that does not vary may receive
    /// contributions, which nothing that varies reads.
    #[inline]
    pub(crate) fn scalar_reverse(&self, p: &[f64], g: &mut [f64], live: &[bool], first: &[u8]) {
        let n_in = self.n_in;
        let steps = self.steps.iter().zip(p.chunks_exact(2)).zip(first);
        for (s, ((st, d), &f)) in steps.enumerate().rev() {
            let id = n_in + s;
            if !live[id] {
                continue;
            }
            let gy = g[id];
            let (a, b) = (st.a as usize, st.b as usize);
            let ga = gy * d[0];
            if f & 1 != 0 {
                g[a] = ga;
            } else {
                g[a] += ga;
            }
            if st.op.is_binary() {
                let gb = gy * d[1];
                if f & 2 != 0 {
                    g[b] = gb;
                } else {
                    g[b] += gb;
                }
            }
        }
    }

    /// A scalar kernel's linearizing forward pass: the outputs, and the partials of
    /// every step for the loads flagged in `wanted`.
    fn scalar_forward_linearize(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<Saved, OpError> {
        let seeded: SmallVec<[bool; 4]> = SmallVec::from_elem(true, self.outputs.len());
        let masks = self.masks(wanted, &seeded);
        let mut r = self.scratch(self.n_ids());
        for (x, &(a, off)) in r.data.iter_mut().zip(&self.loads) {
            *x = inputs[a as usize].data()[off];
        }
        let mut p = self.scratch(2 * self.steps.len());
        self.scalar_linearize(
            &mut r.data,
            &mut p.data,
            &masks.varies,
            crate::eval::tracing(),
        )?;
        for (t, &o) in outputs.iter_mut().zip(&self.outputs) {
            t.data_mut()[0] = r.data[o as usize];
        }
        Ok(Some(Box::new(Partials(p))))
    }

    /// Scalar kernel: fills `r[n_in..]` from the inputs in `r[..n_in]`.
    #[inline]
    fn scalar_forward(&self, r: &mut [f64], trace: bool) -> Result<(), OpError> {
        let n_in = self.n_in;
        for (s, st) in self.steps.iter().enumerate() {
            let v = st.op.value(r[st.a as usize], r[st.b as usize]);
            r[n_in + s] = v;
            if trace && !v.is_finite() {
                return Err(self.scalar_nonfinite(s, r[st.a as usize], v));
            }
        }
        Ok(())
    }

    /// The masks of a reverse sweep in which loads `wanted` vary and outputs `seeded`
    /// have nonzero cotangents: computed once per request (a kernel of 10^5 steps would
    /// otherwise walk its steps twice more per sweep), shared by the threads.
    fn masks(&self, wanted: &[bool], seeded: &[bool]) -> Arc<Masks> {
        if let Ok(m) = self.masks.lock()
            && let Some(m) = m.as_ref()
            && m.wanted == wanted
            && m.seeded == seeded
        {
            return m.clone();
        }
        let varies = std::mem::take(&mut self.varying(wanted).data);
        let live = std::mem::take(&mut self.live(&varies, seeded).data);
        let first = if self.scalar() {
            self.firsts(&live)
        } else {
            Vec::new()
        };
        let m = Arc::new(Masks {
            wanted: wanted.to_vec(),
            seeded: seeded.to_vec(),
            varies,
            live,
            first,
        });
        if let Ok(mut slot) = self.masks.lock() {
            *slot = Some(m.clone());
        }
        m
    }

    /// Which ids carry derivatives: the varying inputs and what depends on them.
    fn varying(&self, wanted: &[bool]) -> Loan<bool> {
        let mut v = loan(&self.spare_flags, 0, true);
        v.data.extend_from_slice(wanted);
        for st in &self.steps {
            let x = v.data[st.a as usize] || (st.op.is_binary() && v.data[st.b as usize]);
            v.data.push(x);
        }
        v
    }

    /// Which steps the reverse sweep visits: varying steps that reach an output whose
    /// cotangent is not zero (a zero cotangent contributes nothing, as in the evaluator).
    fn live(&self, varies: &[bool], seeded: &[bool]) -> Loan<bool> {
        let mut reached = loan(&self.spare_flags, self.n_ids(), true);
        let r = &mut reached.data;
        for (&o, &s) in self.outputs.iter().zip(seeded) {
            r[o as usize] |= s;
        }
        for (s, st) in self.steps.iter().enumerate().rev() {
            let id = self.n_in + s;
            if r[id] && varies[id] {
                r[st.a as usize] = true;
                r[st.b as usize] = true;
            } else {
                r[id] = false;
            }
        }
        reached
    }

    /// Per step of a scalar reverse sweep over the steps flagged in `live`: bit 0 set when
    /// the step's contribution to its first operand is that operand's first (in reverse
    /// order), bit 1 likewise for the second. A first contribution is stored, so the
    /// adjoints need no zeroing and the serial chain of a sweep has no addition; loads and
    /// outputs are zeroed before the sweep and always accumulate.
    fn firsts(&self, live: &[bool]) -> Vec<u8> {
        let mut seen = vec![false; self.n_ids()];
        seen[..self.n_in].fill(true);
        for &o in &self.outputs {
            seen[o as usize] = true;
        }
        let mut first = vec![0u8; self.steps.len()];
        for (s, st) in self.steps.iter().enumerate().rev() {
            if !live[self.n_in + s] {
                continue;
            }
            let (a, b) = (st.a as usize, st.b as usize);
            if !seen[a] {
                first[s] |= 1;
                seen[a] = true;
            }
            if st.op.is_binary() && !seen[b] {
                first[s] |= 2;
                seen[b] = true;
            }
        }
        first
    }

    /// Vector kernel: the forward values of the chunk `[c0, c0 + len)` into `regs`
    /// (`LANES` per step); full sums accumulate into `sums` (`None`: a derivative sweep
    /// recomputing the chunk, which does not need them).
    fn chunk_forward(
        &self,
        ins: &[&[f64]],
        c0: usize,
        len: usize,
        regs: &mut [f64],
        mut sums: Option<&mut [LaneSum]>,
        w: usize,
    ) {
        for (s, st) in self.steps.iter().enumerate() {
            let (lo, hi) = regs.split_at_mut(s * w);
            let dst = &mut hi[..len];
            let lane = |id: u32| self.lane(ins, lo, id as usize, c0, len, w);
            let a = lane(st.a);
            if st.op == ScalarOp::Sum {
                if let Some(sums) = sums.as_deref_mut() {
                    match a {
                        Lane::S(x) => sums[s].add(x),
                        Lane::C(c) => sums[s].add_copies(c, len),
                    }
                }
                continue;
            }
            if st.op.is_binary() {
                let b = lane(st.b);
                binary_lanes(st.op, a, b, dst);
            } else if let Lane::S(x) = a {
                unary_lanes(st.op, x, dst);
            }
        }
    }

    /// Number of instruction inputs.
    fn n_args(&self) -> usize {
        self.writer.len()
    }

    /// Prepares storage for input `a`'s cotangent: zeroes the elements its writer load
    /// does not store (all of them when it has none).
    fn zero_unwritten(&self, a: usize, d: &mut [f64]) {
        match self.writer[a] {
            Some(j) => {
                let off = self.loads[j as usize].1;
                d[..off].fill(0.0);
                d[off + self.numel..].fill(0.0);
            }
            None => d.fill(0.0),
        }
    }

    /// Working storage of a reverse sweep over chunks of `w` lanes.
    fn sweep(&self, w: usize) -> Sweep {
        Sweep {
            adj: self.scratch(self.n_ids() * w),
            state: vec![Adj::Zero; self.n_ids()],
            tmp_a: vec![0.0; w],
            tmp_b: vec![0.0; w],
            tmp_g: vec![0.0; w],
        }
    }

    /// The reverse sweep of one chunk of a vector kernel: `rr` holds the chunk's forward
    /// registers, `sw` the seeded output adjoints (a full sum's cotangent is
    /// `sum_cot[step]`); on return it holds the loads' cotangents.
    #[allow(clippy::too_many_arguments)]
    fn chunk_reverse(
        &self,
        ins: &[&[f64]],
        c0: usize,
        len: usize,
        w: usize,
        rr: &[f64],
        sw: &mut Sweep,
        varies: &[bool],
        live: &[bool],
        sum_cot: &[f64],
    ) {
        let n_in = self.n_in;
        for (s, st) in self.steps.iter().enumerate().rev() {
            let id = n_in + s;
            let gstate = sw.state[id];
            if !live[id] || gstate == Adj::Zero {
                continue;
            }
            let (a, b) = (st.a as usize, st.b as usize);
            if st.op == ScalarOp::Sum {
                sw.add_const(id, a, sum_cot[s], w, len);
                continue;
            }
            let y = &rr[s * w..s * w + len];
            let x = self.lane(ins, rr, a, c0, len, w);
            let bv = self.lane(ins, rr, b, c0, len, w);
            let mut op = st.op;
            let mut gstate = gstate;
            if op == ScalarOp::SqDiff {
                // The difference's adjoint, 2 g (a - b) (the square's formula), into the
                // step's own lanes; then the step passes it on as the difference.
                let (own, rest) = sw.adj.data[id * w..].split_at_mut(w);
                let (g, sign) = match gstate {
                    Adj::Const(k) => (Some(Lane::C(k)), 1.0),
                    Adj::Alias(src, neg) => {
                        let o = (src as usize - id - 1) * w;
                        (
                            Some(Lane::S(&rest[o..o + len])),
                            if neg { -1.0 } else { 1.0 },
                        )
                    }
                    // Its own lanes: scaled in place.
                    _ => (None, 1.0),
                };
                sqdiff_adjoint(x, bv, g, sign, &mut own[..len]);
                sw.state[id] = Adj::Lanes;
                gstate = Adj::Lanes;
                op = ScalarOp::Sub;
            }
            // Operands have smaller ids than the step: split the adjoints there.
            let (lo, hi) = sw.adj.data.split_at_mut(id * w);
            let hi = &*hi;
            let state = &mut sw.state;
            // The step's adjoint: one number, its lanes, or (an alias) a later step's lanes
            // times `gsign` (+-1, so scaling by it is exact), with the id holding them.
            let (gy, gsign, gsrc) = match gstate {
                Adj::Const(k) => (Lane::C(k), 1.0, id),
                Adj::Alias(src, neg) => {
                    let o = (src as usize - id) * w;
                    (
                        Lane::S(&hi[o..o + len]),
                        if neg { -1.0 } else { 1.0 },
                        src as usize,
                    )
                }
                _ => (Lane::S(&hi[..len]), 1.0, id),
            };
            if !op.is_binary() {
                match (op, gy) {
                    (ScalarOp::Neg, Lane::C(k)) => add_const(state, lo, hi, id, a, -k, w, len),
                    (ScalarOp::Neg, Lane::S(_)) if state[a] == Adj::Zero => {
                        state[a] = Adj::Alias(gsrc as u32, gsign > 0.0);
                    }
                    // An operand whose adjoint is an alias gets the alias's lanes plus
                    // this contribution in one pass (the same additions as writing the
                    // alias out first).
                    _ if let Adj::Alias(src, neg) = state[a] => {
                        state[a] = Adj::Lanes;
                        let o = (src as usize - id) * w;
                        let from = Acc::From(&hi[o..o + len], if neg { -1.0 } else { 1.0 });
                        let ga = &mut lo[a * w..a * w + len];
                        adjoint_unary(op, x, y, gy, gsign, ga, from);
                    }
                    _ => {
                        let first = take_lanes(state, lo, hi, id, a, w, len);
                        let ga = &mut lo[a * w..a * w + len];
                        let acc = if first { Acc::Store } else { Acc::Add };
                        adjoint_unary(op, x, y, gy, gsign, ga, acc);
                    }
                }
                continue;
            }
            // Operand `a`'s cotangent, then `b`'s (in that order when a == b).
            for (second, oid) in [(false, a), (true, b)] {
                if !varies[oid] {
                    continue;
                }
                let other = if second { x } else { bv };
                let sign = if second && op == ScalarOp::Sub {
                    -1.0
                } else {
                    1.0
                };
                // A constant partial derivative (of a sum, a difference, a product by a
                // broadcast operand) passes a constant adjoint on as one number.
                match (op, gy, other) {
                    (ScalarOp::Add | ScalarOp::Sub, Lane::C(k), _) => {
                        add_const(state, lo, hi, id, oid, sign * k, w, len);
                        continue;
                    }
                    (ScalarOp::Mul, Lane::C(k), Lane::C(c)) => {
                        add_const(state, lo, hi, id, oid, k * c, w, len);
                        continue;
                    }
                    // The operand's first contribution is +-the step's adjoint: an alias.
                    (ScalarOp::Add | ScalarOp::Sub, Lane::S(_), _) if state[oid] == Adj::Zero => {
                        state[oid] = Adj::Alias(gsrc as u32, sign * gsign < 0.0);
                        continue;
                    }
                    _ => {}
                }
                let first = take_lanes(state, lo, hi, id, oid, w, len);
                let acc = &mut lo[oid * w..oid * w + len];
                match (op, gy, other) {
                    // The partial derivative is 1, -1 or the other operand: a scaled copy
                    // (`c gsign` is exact: `gsign` is +-1).
                    (ScalarOp::Add | ScalarOp::Sub, Lane::S(g), _) => {
                        scaled(acc, g, sign * gsign, first)
                    }
                    (ScalarOp::Mul, Lane::S(g), Lane::C(c)) => scaled(acc, g, c * gsign, first),
                    (ScalarOp::Mul, Lane::C(k), Lane::S(o)) => scaled(acc, o, k, first),
                    _ => {
                        let g = match gy {
                            Lane::S(g) if gsign < 0.0 => {
                                let t = &mut sw.tmp_g[..len];
                                t.iter_mut().zip(g).for_each(|(t, &g)| *t = -g);
                                &*t
                            }
                            _ => gy.slice(&mut sw.tmp_g[..len]),
                        };
                        let xs = x.slice(&mut sw.tmp_a[..len]);
                        let bs = bv.slice(&mut sw.tmp_b[..len]);
                        let b_scalar = matches!(bv, Lane::C(_));
                        adjoint_binary(op, second, xs, bs, y, g, acc, b_scalar, first);
                    }
                }
            }
        }
    }

    /// Stores (a writer load, [`Fused::zero_unwritten`]) or adds (the others) the loads'
    /// adjoint lanes of the chunk at `c0` into the part's cotangents `dst` (a broadcast
    /// load into its block sum; an addition below the part's own range into its stash).
    fn emit(&self, sw: &Sweep, c0: usize, len: usize, w: usize, dst: &mut PartDst<'_>) {
        let g = &sw.adj.data;
        for &j in &self.emit_order {
            let j = j as usize;
            let (a, off) = self.loads[j];
            let Some((base, r)) = &mut dst.own[a as usize] else {
                continue;
            };
            let base = *base;
            // An alias reads its source's lanes (negated when `neg`).
            let (state, gj, neg) = match sw.state[j] {
                Adj::Alias(src, neg) => {
                    let o = src as usize * w;
                    (Adj::Lanes, &g[o..o + len], neg)
                }
                st => (st, &g[j * w..j * w + len], false),
            };
            if self.scalar_in[j] {
                let Some(acc) = dst.out.bsums.last_mut().map(|b| &mut b[j]) else {
                    continue;
                };
                match state {
                    Adj::Const(k) => *acc += k * len as f64,
                    Adj::Lanes => {
                        let mut s = *acc;
                        for &v in gj {
                            s += if neg { -v } else { v };
                        }
                        *acc = s;
                    }
                    _ => {}
                }
                continue;
            }
            let at = off + c0;
            if self.writer[a as usize] == Some(j as u32) {
                // A writer's range is always in its part's own range.
                let d = &mut r[at - base..at - base + len];
                match state {
                    Adj::Const(k) => d.fill(k),
                    Adj::Lanes if neg => d.iter_mut().zip(gj).for_each(|(d, &v)| *d = -v),
                    Adj::Lanes => d.copy_from_slice(gj),
                    _ => d.fill(0.0),
                }
                continue;
            }
            if matches!(state, Adj::Zero) {
                continue;
            }
            // The elements below the own range belong to an earlier part: stashed.
            let below = base.saturating_sub(at).min(len);
            if below > 0 {
                let vals: Vec<f64> = match state {
                    Adj::Const(k) => vec![k; below],
                    _ if neg => gj[..below].iter().map(|&v| -v).collect(),
                    _ => gj[..below].to_vec(),
                };
                dst.out.stash.push((a, at, vals));
                if below == len {
                    continue;
                }
            }
            let d = &mut r[at + below - base..at + len - base];
            let gj = &gj[below..];
            match state {
                Adj::Const(k) => d.iter_mut().for_each(|d| *d += k),
                Adj::Lanes if neg => d.iter_mut().zip(gj).for_each(|(d, &v)| *d -= v),
                Adj::Lanes => d.iter_mut().zip(gj).for_each(|(d, &v)| *d += v),
                _ => {}
            }
        }
    }

    /// The element ranges `[start, end)` of a chunk loop's parts: one per block of
    /// [`SUM_BLOCK`] elements, on a rayon pool of several threads. A kernel of one
    /// block, or evaluated outside a rayon pool (where handing work to the pool would put
    /// the calling thread to sleep and wake it), or on a pool of one thread, is one part,
    /// run on the calling thread. On a pool's thread the parts are joined (`rayon`'s
    /// work stealing): parts that no idle thread takes run on the calling thread, so a
    /// busy pool costs nothing but the bookkeeping, and a thread that comes late still
    /// finds blocks to take. (One part per thread measured the same on 2 cores.)
    fn parts(&self) -> SmallVec<[(usize, usize); 8]> {
        let n = self.numel;
        if n <= SUM_BLOCK
            || rayon::current_thread_index().is_none()
            || rayon::current_num_threads() < 2
        {
            return smallvec::smallvec![(0, n)];
        }
        (0..n)
            .step_by(SUM_BLOCK)
            .map(|s| (s, (s + SUM_BLOCK).min(n)))
            .collect()
    }

    /// Input `a`'s cotangent buffer `d` cut into the parts' own ranges: from each part's
    /// first element of the writer load's range (the first part from 0), so that no part
    /// stores into another's range; an input without a writer belongs to the first part.
    fn own_ranges<'a>(
        &self,
        a: usize,
        d: &'a mut [f64],
        parts: &[(usize, usize)],
    ) -> Vec<(usize, &'a mut [f64])> {
        let len = d.len();
        let starts: SmallVec<[usize; 8]> = (0..parts.len())
            .map(|p| match (p, self.writer[a]) {
                (0, _) => 0,
                (_, Some(j)) => self.loads[j as usize].1 + parts[p].0,
                (_, None) => len,
            })
            .collect();
        let pieces = cut(d, &starts);
        starts.into_iter().zip(pieces).collect()
    }

    /// A part's destinations with nothing in them yet.
    fn part_dst<'a>(&self) -> PartDst<'a> {
        PartDst {
            own: (0..self.n_args()).map(|_| None).collect(),
            out: PartOut::default(),
        }
    }

    /// Merges the full sums of the next block into `sums`.
    fn absorb_sums(&self, sums: &mut [LaneSum], block: &[LaneSum]) {
        for ((s, st), b) in sums.iter_mut().zip(&self.steps).zip(block) {
            if st.op == ScalarOp::Sum {
                s.absorb(b);
            }
        }
    }

    /// Adds the parts' stashed contributions, then the broadcast loads' block sums, into
    /// the inputs' cotangents `res`, part after part and block after block: the order of
    /// a loop on one thread (elementwise contributions first, then the sums), whatever the
    /// number of parts.
    fn merge_parts(&self, outs: &[PartOut], res: &mut [Option<&mut [f64]>]) {
        for (a, at, vals) in outs.iter().flat_map(|p| &p.stash) {
            if let Some(r) = &mut res[*a as usize] {
                r[*at..*at + vals.len()]
                    .iter_mut()
                    .zip(vals)
                    .for_each(|(d, &v)| *d += v);
            }
        }
        for b in outs.iter().flat_map(|p| &p.bsums) {
            for &j in &self.emit_order {
                let (a, off) = self.loads[j as usize];
                if let (true, Some(r)) = (self.scalar_in[j as usize], &mut res[a as usize]) {
                    r[off] += b[j as usize];
                }
            }
        }
    }

    /// Whether this is a vector kernel whose every output is a full sum: its derivatives
    /// are then the gradients of those sums, which a linearizing pass computes in the same
    /// chunked pass as the values (`Operator::forward_linearize`), so no input is kept
    /// and nothing is recomputed.
    fn sums_only(&self) -> bool {
        !self.scalar()
            && self
                .outputs
                .iter()
                .all(|&o| self.steps[o as usize - self.n_in].op == ScalarOp::Sum)
    }

    /// The values and, per output and varying input, the gradient of the output (a full
    /// sum) with respect to that input, in one pass over the chunks.
    fn forward_gradients(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        varies_in: &[bool],
    ) -> Result<Precomputed, OpError> {
        let data: SmallVec<[&[f64]; 8]> = inputs.iter().map(|t| t.data()).collect();
        let ins = self.load_slices(&data);
        if crate::eval::tracing() {
            // The tracing pass names the step that produced a non-finite value.
            self.vector_forward(&ins, outputs, true, false)?;
        }
        let n = self.numel;
        let w = LANES.min(n);
        let varies = self.varying(&self.per_load(varies_in));
        let varies = &varies.data;
        let lives: SmallVec<[Loan<bool>; 2]> = (0..self.outputs.len())
            .map(|k| {
                let seeded: SmallVec<[bool; 4]> = (0..self.outputs.len()).map(|i| i == k).collect();
                self.live(varies, &seeded)
            })
            .collect();
        let mut grads: Vec<Vec<Option<Regs>>> = (0..self.outputs.len())
            .map(|_| {
                (0..self.n_args())
                    .map(|a| {
                        varies_in[a].then(|| {
                            let mut g = loan(&self.spare, data[a].len(), false);
                            self.zero_unwritten(a, &mut g.data);
                            g
                        })
                    })
                    .collect()
            })
            .collect();
        let parts = self.parts();
        // Each part's cotangent destinations, one per output.
        let mut items: Vec<((usize, usize), Vec<PartDst<'_>>)> = parts
            .iter()
            .map(|&r| {
                (
                    r,
                    (0..self.outputs.len()).map(|_| self.part_dst()).collect(),
                )
            })
            .collect();
        for (k, row) in grads.iter_mut().enumerate() {
            for (a, g) in row.iter_mut().enumerate() {
                if let Some(g) = g {
                    for (item, own) in items
                        .iter_mut()
                        .zip(self.own_ranges(a, &mut g.data, &parts))
                    {
                        item.1[k].own[a] = Some(own);
                    }
                }
            }
        }
        let results = on_parts(items, |((start, end), mut dsts)| {
            let mut regs = self.scratch(self.steps.len() * w);
            let mut sweep = self.sweep(w);
            let mut sum_cot: SmallVec<[f64; 4]> = SmallVec::from_elem(0.0, self.steps.len());
            let mut blocks: Vec<SmallVec<[LaneSum; 4]>> = Vec::new();
            let mut c0 = start;
            while c0 < end {
                let len = w.min(end - c0);
                if c0 % SUM_BLOCK == 0 {
                    blocks.push(SmallVec::from_elem(LaneSum::new(), self.steps.len()));
                    for d in &mut dsts {
                        d.out.bsums.push(SmallVec::from_elem(0.0, self.n_in));
                    }
                }
                let sums = blocks.last_mut().map(|b| &mut b[..]);
                self.chunk_forward(&ins, c0, len, &mut regs.data, sums, w);
                for (k, &o) in self.outputs.iter().enumerate() {
                    let s = o as usize - self.n_in;
                    sum_cot.fill(0.0);
                    sum_cot[s] = 1.0;
                    sweep.state.fill(Adj::Zero);
                    sweep.state[o as usize] = Adj::Lanes;
                    let live = &lives[k].data;
                    self.chunk_reverse(
                        &ins, c0, len, w, &regs.data, &mut sweep, varies, live, &sum_cot,
                    );
                    self.emit(&sweep, c0, len, w, &mut dsts[k]);
                }
                c0 += len;
            }
            let outs: Vec<PartOut> = dsts.into_iter().map(|d| d.out).collect();
            (blocks, outs)
        });
        let mut sums: SmallVec<[LaneSum; 4]> =
            SmallVec::from_elem(LaneSum::new(), self.steps.len());
        let mut outs: Vec<Vec<PartOut>> = (0..self.outputs.len()).map(|_| Vec::new()).collect();
        for (blocks, part) in results {
            for b in &blocks {
                self.absorb_sums(&mut sums, b);
            }
            for (k, o) in part.into_iter().enumerate() {
                outs[k].push(o);
            }
        }
        for (k, row) in grads.iter_mut().enumerate() {
            let mut res: SmallVec<[Option<&mut [f64]>; 8]> = row
                .iter_mut()
                .map(|g| g.as_mut().map(|g| &mut g.data[..]))
                .collect();
            self.merge_parts(&outs[k], &mut res);
        }
        for (t, &o) in outputs.iter_mut().zip(&self.outputs) {
            t.data_mut()[0] = sums[o as usize - self.n_in].total();
        }
        let grads = grads
            .into_iter()
            .map(|row| {
                row.into_iter()
                    .map(|g| g.map(|g| Mutex::new(Some(g))))
                    .collect()
            })
            .collect();
        Ok(Precomputed { grads })
    }

    /// The input cotangents from precomputed gradients: `sum_k c_k grad_k` (collected into
    /// fresh storage, which is written once and never zero-filled). On the last sweep
    /// ([`DerivArgs::last_sweep`]) a gradient that is the whole cotangent (one term,
    /// `c = 1`) is moved out, not copied.
    fn scale_precomputed(
        &self,
        pre: &Precomputed,
        args: &DerivArgs<'_>,
        cot: &[Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        (0..self.n_args())
            .map(|a| {
                if !wanted[a] {
                    return Ok(None);
                }
                let present: SmallVec<[(f64, &GradSlot); 4]> = cot
                    .iter()
                    .zip(&pre.grads)
                    .filter_map(|(c, g)| g[a].as_ref().map(|g| (c.data()[0], g)))
                    .collect();
                let shape = args.input_shape(a).clone();
                match present[..] {
                    [] => return Ok(Some(args.zeros(&shape))),
                    [(c, g)] if c == 1.0 && args.last_sweep() => {
                        let mut g = g.lock().map_err(|_| moved_out())?;
                        let data = g.as_mut().map(|g| std::mem::take(&mut g.data));
                        *g = None;
                        return Tensor::new(shape, data.ok_or_else(moved_out)?).map(Some);
                    }
                    _ => {}
                }
                let mut d: Vec<f64> = Vec::new();
                for (k, &(c, g)) in present.iter().enumerate() {
                    let g = g.lock().map_err(|_| moved_out())?;
                    let g = &g.as_ref().ok_or_else(moved_out)?.data;
                    if k == 0 {
                        d = if c == 1.0 {
                            g.to_vec()
                        } else {
                            g.iter().map(|&g| c * g).collect()
                        };
                    } else {
                        d.iter_mut().zip(g).for_each(|(d, &g)| *d += c * g);
                    }
                }
                Tensor::new(shape, d).map(Some)
            })
            .collect()
    }

    /// The lanes of id `id` in the chunk at `c0`: a load's elements (or its one element,
    /// broadcast), or a step's registers in `regs`.
    #[inline(always)]
    fn lane<'a>(
        &self,
        ins: &[&'a [f64]],
        regs: &'a [f64],
        id: usize,
        c0: usize,
        len: usize,
        w: usize,
    ) -> Lane<'a> {
        if id < self.n_in {
            if self.scalar_in[id] {
                Lane::C(ins[id][0])
            } else {
                Lane::S(&ins[id][c0..c0 + len])
            }
        } else {
            let o = (id - self.n_in) * w;
            Lane::S(&regs[o..o + len])
        }
    }

    /// Elements of the registers of every chunk (what a linearizing pass keeps).
    fn kept_len(&self) -> usize {
        let w = LANES.min(self.numel);
        self.numel.div_ceil(w) * w * self.steps.len()
    }

    fn vector_forward(
        &self,
        ins: &[&[f64]],
        outputs: &mut [Tensor],
        trace: bool,
        save: bool,
    ) -> Result<Saved, OpError> {
        if trace {
            return self.traced_forward(ins, outputs).map(|()| None);
        }
        let n = self.numel;
        let w = LANES.min(n);
        let keep = save && self.kept_len() <= KEEP_LIMIT;
        let sw = self.steps.len() * w;
        let parts = self.parts();
        let starts: SmallVec<[usize; 8]> = parts.iter().map(|p| p.0).collect();
        let mut kept = keep.then(|| self.scratch(self.kept_len()));
        // Each part's piece of the kept registers and of the outputs (`None`: a full sum).
        let mut items: Vec<((usize, usize), Piece<'_>, Vec<Piece<'_>>)> = match &mut kept {
            Some(k) => {
                let at: SmallVec<[usize; 8]> = starts.iter().map(|&s| s / w * sw).collect();
                parts
                    .iter()
                    .zip(cut(&mut k.data, &at))
                    .map(|(&r, k)| (r, Some(k), Vec::new()))
                    .collect()
            }
            None => parts.iter().map(|&r| (r, None, Vec::new())).collect(),
        };
        for (t, &o) in outputs.iter_mut().zip(&self.outputs) {
            if self.steps[o as usize - self.n_in].op == ScalarOp::Sum {
                items.iter_mut().for_each(|it| it.2.push(None));
            } else {
                for (it, piece) in items.iter_mut().zip(cut(t.data_mut(), &starts)) {
                    it.2.push(Some(piece));
                }
            }
        }
        let has_sums = self.steps.iter().any(|st| st.op == ScalarOp::Sum);
        let results = on_parts(items, |((start, end), mut kept, mut outs)| {
            let mut scratch = self.scratch(if kept.is_some() { 0 } else { sw });
            let mut blocks: Vec<SmallVec<[LaneSum; 4]>> = Vec::new();
            let mut c0 = start;
            while c0 < end {
                let len = w.min(end - c0);
                if has_sums && c0 % SUM_BLOCK == 0 {
                    blocks.push(SmallVec::from_elem(LaneSum::new(), self.steps.len()));
                }
                let regs = match &mut kept {
                    Some(k) => &mut k[(c0 - start) / w * sw..][..sw],
                    None => &mut scratch.data[..],
                };
                self.chunk_forward(ins, c0, len, regs, blocks.last_mut().map(|b| &mut b[..]), w);
                for (piece, &o) in outs.iter_mut().zip(&self.outputs) {
                    if let Some(piece) = piece {
                        let s = o as usize - self.n_in;
                        piece[c0 - start..c0 - start + len]
                            .copy_from_slice(&regs[s * w..s * w + len]);
                    }
                }
                c0 += len;
            }
            blocks
        });
        let mut sums: SmallVec<[LaneSum; 4]> =
            SmallVec::from_elem(LaneSum::new(), self.steps.len());
        for b in results.iter().flatten() {
            self.absorb_sums(&mut sums, b);
        }
        for (t, &o) in outputs.iter_mut().zip(&self.outputs) {
            let s = o as usize - self.n_in;
            if self.steps[s].op == ScalarOp::Sum {
                t.data_mut()[0] = sums[s].total();
            }
        }
        Ok(kept.map(|k| Box::new(Chunks(k)) as Box<dyn std::any::Any + Send + Sync>))
    }

    /// The forward values in one chunk over the whole tensor, checking each step's
    /// values in order, so that the first step that produces a non-finite value is the
    /// one reported (`--trace-nan`).
    fn traced_forward(&self, ins: &[&[f64]], outputs: &mut [Tensor]) -> Result<(), OpError> {
        let n = self.numel;
        let mut regs = self.scratch(self.steps.len() * n);
        let mut sums: SmallVec<[LaneSum; 4]> =
            SmallVec::from_elem(LaneSum::new(), self.steps.len());
        self.chunk_forward(ins, 0, n, &mut regs.data, Some(&mut sums), n);
        for (s, st) in self.steps.iter().enumerate() {
            let total = [sums[s].total()];
            let vals = if st.op == ScalarOp::Sum {
                &total[..]
            } else {
                &regs.data[s * n..(s + 1) * n]
            };
            if let Some((i, v)) = crate::eval::first_nonfinite(vals) {
                if st.op == ScalarOp::SqDiff {
                    // The difference, or (when it is finite) its square, failed.
                    let lane = |id: u32| self.lane(ins, &regs.data, id as usize, 0, n, n).at(i);
                    let d = lane(st.a) - lane(st.b);
                    if d.is_finite() {
                        return Err(self.nonfinite(s, 1, i, v));
                    }
                    return Err(self.nonfinite(s, 0, i, d));
                }
                return Err(self.nonfinite(s, 0, i, v));
            }
        }
        for (t, &o) in outputs.iter_mut().zip(&self.outputs) {
            let s = o as usize - self.n_in;
            if self.steps[s].op == ScalarOp::Sum {
                t.data_mut()[0] = sums[s].total();
            } else {
                t.data_mut().copy_from_slice(&regs.data[s * n..(s + 1) * n]);
            }
        }
        Ok(())
    }
}

/// `dst = f(x)` over a chunk, one loop per function.
#[inline]
fn unary_lanes(op: ScalarOp, x: &[f64], dst: &mut [f64]) {
    use ScalarOp::*;
    macro_rules! map {
        ($f:expr) => {
            for (d, &v) in dst.iter_mut().zip(x) {
                *d = $f(v);
            }
        };
    }
    match op {
        Neg => map!(|v: f64| -v),
        Sin => map!(f64::sin),
        Cos => map!(f64::cos),
        Tan => map!(f64::tan),
        Exp => map!(f64::exp),
        Log => map!(f64::ln),
        Sqrt => map!(f64::sqrt),
        Tanh => map!(f64::tanh),
        Abs => map!(f64::abs),
        Square => map!(|v: f64| v * v),
        op => map!(|v: f64| op.value(v, 0.0)),
    }
}

/// `dst = f(a, b)` over a chunk, one loop per function and operand form.
#[inline]
fn binary_lanes(op: ScalarOp, a: Lane<'_>, b: Lane<'_>, dst: &mut [f64]) {
    use ScalarOp::*;
    macro_rules! zip {
        ($f:expr) => {
            match (a, b) {
                (Lane::S(a), Lane::S(b)) => {
                    for ((d, &x), &y) in dst.iter_mut().zip(a).zip(b) {
                        *d = $f(x, y);
                    }
                }
                (Lane::S(a), Lane::C(y)) => {
                    for (d, &x) in dst.iter_mut().zip(a) {
                        *d = $f(x, y);
                    }
                }
                (Lane::C(x), Lane::S(b)) => {
                    for (d, &y) in dst.iter_mut().zip(b) {
                        *d = $f(x, y);
                    }
                }
                (Lane::C(x), Lane::C(y)) => dst.fill($f(x, y)),
            }
        };
    }
    match op {
        Add => zip!(|x: f64, y: f64| x + y),
        Sub => zip!(|x: f64, y: f64| x - y),
        Mul => zip!(|x: f64, y: f64| x * y),
        Div => zip!(|x: f64, y: f64| x / y),
        SqDiff => zip!(|x: f64, y: f64| {
            let d = x - y;
            d * d
        }),
        op => zip!(|x: f64, y: f64| op.value(x, y)),
    }
}

impl Operator for Fused {
    fn name(&self) -> &str {
        "fused"
    }

    fn output_shapes(&self, _inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        Ok(self.out_shapes.clone())
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        save: bool,
    ) -> Result<Saved, OpError> {
        let trace = crate::eval::tracing();
        if self.scalar() && save {
            let all: SmallVec<[bool; 8]> = SmallVec::from_elem(true, self.n_in);
            return self.scalar_forward_linearize(inputs, outputs, &all);
        }
        if self.scalar() {
            let mut r = self.scratch(self.n_ids());
            for (x, &(a, off)) in r.data.iter_mut().zip(&self.loads) {
                *x = inputs[a as usize].data()[off];
            }
            self.scalar_forward(&mut r.data, trace)?;
            for (t, &o) in outputs.iter_mut().zip(&self.outputs) {
                t.data_mut()[0] = r.data[o as usize];
            }
            return Ok(None);
        }
        let data: SmallVec<[&[f64]; 8]> = inputs.iter().map(|t| t.data()).collect();
        self.vector_forward(&self.load_slices(&data), outputs, trace, save)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        if self.scalar() || self.sums_only() {
            // The saved registers (or the precomputed gradients) hold every value the
            // sweeps read.
            Uses::NONE
        } else {
            // The sweeps recompute each chunk from the inputs.
            Uses::INPUTS
        }
    }

    fn forward_linearize(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        varies: &[bool],
    ) -> Result<Saved, OpError> {
        if self.scalar() {
            return self.scalar_forward_linearize(inputs, outputs, &self.per_load(varies));
        }
        if !self.sums_only() {
            return self.forward(inputs, outputs, true);
        }
        let pre = self.forward_gradients(inputs, outputs, varies)?;
        Ok(Some(Box::new(pre)))
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let seeded: SmallVec<[bool; 4]> = cot
            .iter()
            .map(|c| c.data().iter().any(|&x| x != 0.0))
            .collect();
        let masks = self.masks(&self.per_load(wanted), &seeded);
        let (varies, live) = (&masks.varies[..], &masks.live[..]);
        let n_in = self.n_in;
        if self.scalar() {
            let p = &args.saved::<Partials>()?.0.data;
            let mut adj = self.scratch(self.n_ids());
            let g = &mut adj.data;
            g[..n_in].fill(0.0);
            for &o in &self.outputs {
                g[o as usize] = 0.0;
            }
            for (c, &o) in cot.iter().zip(&self.outputs) {
                g[o as usize] += c.data()[0];
            }
            self.scalar_reverse(p, g, live, &masks.first);
            let mut out: InputCotangents = (0..self.n_args())
                .map(|a| wanted[a].then(|| args.zeros(args.input_shape(a))))
                .collect();
            for (j, &(a, off)) in self.loads.iter().enumerate() {
                if let Some(t) = &mut out[a as usize] {
                    t.data_mut()[off] += g[j];
                }
            }
            return Ok(out);
        }
        if let Ok(pre) = args.saved::<Precomputed>() {
            return self.scale_precomputed(pre, args, cot, wanted);
        }
        // Vector kernel: recompute each chunk (or read the kept one), then sweep it
        // backwards.
        let n = self.numel;
        let w = LANES.min(n);
        let data: SmallVec<[&[f64]; 8]> = (0..self.n_args())
            .map(|a| args.input(a).map(|t| t.data()))
            .collect::<Result<_, _>>()?;
        let ins = self.load_slices(&data);
        let mut res: InputCotangents = (0..self.n_args())
            .map(|a| {
                wanted[a].then(|| {
                    let mut t = args.uninit(args.input_shape(a));
                    self.zero_unwritten(a, t.data_mut());
                    t
                })
            })
            .collect();
        let kept = args.saved::<Chunks>().ok().map(|c| &c.0.data[..]);
        let sw = self.steps.len() * w;
        // A full sum's cotangent is one number, used by the sum's own step alone.
        let mut sum_cot: SmallVec<[f64; 4]> = SmallVec::from_elem(0.0, self.steps.len());
        for (c, &o) in cot.iter().zip(&self.outputs) {
            let s = o as usize - n_in;
            if self.steps[s].op == ScalarOp::Sum {
                sum_cot[s] = c.data()[0];
            }
        }
        let parts = self.parts();
        let mut items: Vec<((usize, usize), PartDst<'_>)> =
            parts.iter().map(|&r| (r, self.part_dst())).collect();
        for (a, r) in res.iter_mut().enumerate() {
            if let Some(t) = r {
                for (item, own) in items
                    .iter_mut()
                    .zip(self.own_ranges(a, t.data_mut(), &parts))
                {
                    item.1.own[a] = Some(own);
                }
            }
        }
        let cot = &*cot;
        let outs = on_parts(items, |((start, end), mut dst)| {
            let mut regs = self.scratch(if kept.is_some() { 0 } else { sw });
            let mut sweep = self.sweep(w);
            let mut c0 = start;
            while c0 < end {
                let len = w.min(end - c0);
                if c0 % SUM_BLOCK == 0 {
                    dst.out.bsums.push(SmallVec::from_elem(0.0, n_in));
                }
                let rr: &[f64] = match kept {
                    Some(k) => &k[(c0 / w) * sw..(c0 / w + 1) * sw],
                    None => {
                        self.chunk_forward(&ins, c0, len, &mut regs.data, None, w);
                        &regs.data
                    }
                };
                sweep.state.fill(Adj::Zero);
                for (k, (c, &o)) in cot.iter().zip(&self.outputs).enumerate() {
                    if !seeded[k] {
                        continue;
                    }
                    let o = o as usize;
                    if self.steps[o - n_in].op != ScalarOp::Sum {
                        sweep.adj.data[o * w..o * w + len].copy_from_slice(&c.data()[c0..c0 + len]);
                    }
                    sweep.state[o] = Adj::Lanes;
                }
                self.chunk_reverse(&ins, c0, len, w, rr, &mut sweep, varies, live, &sum_cot);
                self.emit(&sweep, c0, len, w, &mut dst);
                c0 += len;
            }
            dst.out
        });
        {
            let mut dst: SmallVec<[Option<&mut [f64]>; 8]> = res
                .iter_mut()
                .map(|r| r.as_mut().map(|t| t.data_mut()))
                .collect();
            self.merge_parts(&outs, &mut dst);
        }
        Ok(res)
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let n_in = self.n_in;
        let wanted: SmallVec<[bool; 8]> = tan.iter().map(Option::is_some).collect();
        let varies = self.varying(&self.per_load(&wanted));
        let varies = &varies.data;
        if self.scalar() {
            let p = &args.saved::<Partials>()?.0.data;
            let mut t = self.regs(self.n_ids());
            let dt = &mut t.data;
            for (j, &(a, off)) in self.loads.iter().enumerate() {
                dt[j] = tan[a as usize].map_or(0.0, |t| t.data()[off]);
            }
            for ((s, st), d) in self.steps.iter().enumerate().zip(p.chunks_exact(2)) {
                let id = n_in + s;
                if !varies[id] {
                    continue;
                }
                let (a, b) = (st.a as usize, st.b as usize);
                let mut v = if varies[a] { d[0] * dt[a] } else { 0.0 };
                if st.op.is_binary() && varies[b] {
                    v += d[1] * dt[b];
                }
                dt[id] = v;
            }
            return self
                .outputs
                .iter()
                .zip(&self.out_shapes)
                .map(|(&o, sh)| Tensor::new(sh.clone(), vec![dt[o as usize]]))
                .collect();
        }
        if let Ok(pre) = args.saved::<Precomputed>() {
            // d output_k = sum over inputs of grad_k . tangent.
            return self
                .outputs
                .iter()
                .enumerate()
                .map(|(k, _)| {
                    let mut acc = LaneSum::new();
                    for (a, t) in tan.iter().enumerate() {
                        if let (Some(t), Some(g)) = (t, &pre.grads[k][a]) {
                            let g = g.lock().map_err(|_| moved_out())?;
                            let g = &g.as_ref().ok_or_else(moved_out)?.data;
                            let prod: Vec<f64> =
                                g.iter().zip(t.data()).map(|(g, t)| g * t).collect();
                            acc.add(&prod);
                        }
                    }
                    Tensor::new(self.out_shapes[k].clone(), vec![acc.total()])
                })
                .collect();
        }
        let n = self.numel;
        let w = LANES.min(n);
        let data: SmallVec<[&[f64]; 8]> = (0..self.n_args())
            .map(|a| args.input(a).map(|t| t.data()))
            .collect::<Result<_, _>>()?;
        let ins = self.load_slices(&data);
        let tdata: SmallVec<[&[f64]; 8]> = tan
            .iter()
            .zip(&data)
            .map(|(t, d)| t.map_or(*d, |t| t.data()))
            .collect();
        // Each load's tangent (a load of an input without a tangent does not vary).
        let tins = self.load_slices(&tdata);
        let mut outs: OutputTangents = self.out_shapes.iter().map(|sh| args.zeros(sh)).collect();
        let mut regs = self.scratch(self.steps.len() * w);
        let mut dt = self.scratch(self.steps.len() * w);
        let mut tsums: SmallVec<[LaneSum; 4]> =
            SmallVec::from_elem(LaneSum::new(), self.steps.len());
        let mut c0 = 0;
        while c0 < n {
            let len = w.min(n - c0);
            self.chunk_forward(&ins, c0, len, &mut regs.data, None, w);
            for (s, st) in self.steps.iter().enumerate() {
                let id = n_in + s;
                if !varies[id] {
                    continue;
                }
                let (lo, hi) = dt.data.split_at_mut(s * w);
                let d = &mut hi[..len];
                let tl = |id: usize| -> Option<Lane<'_>> {
                    if !varies[id] {
                        None
                    } else if id < n_in {
                        let t = tins[id];
                        Some(if self.scalar_in[id] {
                            Lane::C(t[0])
                        } else {
                            Lane::S(&t[c0..c0 + len])
                        })
                    } else {
                        let o = (id - n_in) * w;
                        Some(Lane::S(&lo[o..o + len]))
                    }
                };
                let val = |id: usize| -> Lane<'_> {
                    if id < n_in {
                        if self.scalar_in[id] {
                            Lane::C(ins[id][0])
                        } else {
                            Lane::S(&ins[id][c0..c0 + len])
                        }
                    } else {
                        let o = (id - n_in) * w;
                        Lane::S(&regs.data[o..o + len])
                    }
                };
                let (a, b) = (st.a as usize, st.b as usize);
                if st.op == ScalarOp::Sum {
                    match tl(a) {
                        Some(Lane::S(t)) => tsums[s].add(t),
                        Some(Lane::C(c)) => tsums[s].add_copies(c, len),
                        None => {}
                    }
                    continue;
                }
                let y = &regs.data[s * w..s * w + len];
                let x = val(a);
                if st.op.is_binary() {
                    let (bv, ta, tb) = (val(b), tl(a), tl(b));
                    for i in 0..len {
                        d[i] = st.op.binary_jvp(
                            x.at(i),
                            bv.at(i),
                            y[i],
                            ta.map(|t| t.at(i)),
                            tb.map(|t| t.at(i)),
                        );
                    }
                } else if let Some(ta) = tl(a) {
                    for i in 0..len {
                        d[i] = st.op.unary_times(x.at(i), y[i], ta.at(i));
                    }
                }
            }
            for (t, &o) in outs.iter_mut().zip(&self.outputs) {
                let s = o as usize - n_in;
                if varies[o as usize] && self.steps[s].op != ScalarOp::Sum {
                    t.data_mut()[c0..c0 + len].copy_from_slice(&dt.data[s * w..s * w + len]);
                }
            }
            c0 += len;
        }
        for (t, &o) in outs.iter_mut().zip(&self.outputs) {
            let s = o as usize - n_in;
            if varies[o as usize] && self.steps[s].op == ScalarOp::Sum {
                t.data_mut()[0] = tsums[s].total();
            }
        }
        Ok(outs)
    }

    fn has_jvp(&self) -> bool {
        true
    }
}

/// Adds `c` to every lane of `id`'s adjoint (a constant stays one number). `lanes`
/// holds the adjoint lanes of the ids below `base`, `hi` those from `base` on (where every
/// alias source is).
#[allow(clippy::too_many_arguments)]
#[inline]
fn add_const(
    state: &mut [Adj],
    lanes: &mut [f64],
    hi: &[f64],
    base: usize,
    id: usize,
    c: f64,
    w: usize,
    len: usize,
) {
    match state[id] {
        Adj::Zero => state[id] = Adj::Const(c),
        Adj::Const(k) => state[id] = Adj::Const(k + c),
        Adj::Lanes => lanes[id * w..id * w + len].iter_mut().for_each(|d| *d += c),
        Adj::Alias(..) => {
            take_lanes(state, lanes, hi, base, id, w, len);
            lanes[id * w..id * w + len].iter_mut().for_each(|d| *d += c);
        }
    }
}

/// Makes `id`'s adjoint lanes hold its value (a constant or an alias is written out)
/// and says whether this is their first write; `lanes`, `hi` and `base` as for
/// [`add_const`].
#[inline]
fn take_lanes(
    state: &mut [Adj],
    lanes: &mut [f64],
    hi: &[f64],
    base: usize,
    id: usize,
    w: usize,
    len: usize,
) -> bool {
    match state[id] {
        Adj::Zero => {
            state[id] = Adj::Lanes;
            true
        }
        Adj::Lanes => false,
        Adj::Const(k) => {
            lanes[id * w..id * w + len].fill(k);
            state[id] = Adj::Lanes;
            false
        }
        Adj::Alias(src, neg) => {
            let o = (src as usize - base) * w;
            let (d, g) = (&mut lanes[id * w..id * w + len], &hi[o..o + len]);
            if neg {
                d.iter_mut().zip(g).for_each(|(d, &g)| *d = -g);
            } else {
                d.copy_from_slice(g);
            }
            state[id] = Adj::Lanes;
            false
        }
    }
}

/// The adjoint of the difference inside a `SqDiff` step, `2 g (a - b)` (the square's
/// formula, `2 g x`, with x = a - b rounded as the difference rounds it), into `own`;
/// `g`: one number, another step's lanes (times `sign`, +-1), or `None`: `own` itself.
fn sqdiff_adjoint(a: Lane<'_>, b: Lane<'_>, g: Option<Lane<'_>>, sign: f64, own: &mut [f64]) {
    // `$g(i, own[i])`: the step's adjoint at lane i.
    macro_rules! each {
        ($g:expr) => {
            match (a, b) {
                (Lane::S(a), Lane::S(b)) => {
                    for (i, (&x, &y)) in a.iter().zip(b).enumerate() {
                        let g = $g(i, own[i]);
                        own[i] = 2.0 * g * (x - y);
                    }
                }
                (Lane::S(a), Lane::C(y)) => {
                    for (i, &x) in a.iter().enumerate() {
                        let g = $g(i, own[i]);
                        own[i] = 2.0 * g * (x - y);
                    }
                }
                (Lane::C(x), Lane::S(b)) => {
                    for (i, &y) in b.iter().enumerate() {
                        let g = $g(i, own[i]);
                        own[i] = 2.0 * g * (x - y);
                    }
                }
                (Lane::C(x), Lane::C(y)) => {
                    for i in 0..own.len() {
                        let g = $g(i, own[i]);
                        own[i] = 2.0 * g * (x - y);
                    }
                }
            }
        };
    }
    match g {
        Some(Lane::C(k)) => each!(|_, _| k),
        Some(Lane::S(g)) if sign < 0.0 => each!(|i: usize, _| -g[i]),
        Some(Lane::S(g)) => each!(|i: usize, _| g[i]),
        None => each!(|_, o: f64| o),
    }
}

/// `acc += c g` (with `first`, `acc = c g`) over a chunk.
#[inline]
fn scaled(acc: &mut [f64], g: &[f64], c: f64, first: bool) {
    if first {
        acc.iter_mut().zip(g).for_each(|(d, &g)| *d = g * c);
    } else {
        acc.iter_mut().zip(g).for_each(|(d, &g)| *d += g * c);
    }
}

/// How an accumulation writes an operand's adjoint lanes: stores its contribution (the
/// first), adds it, or stores `base s + contribution` (an alias's lanes `base`, times its
/// sign `s`, written out and added to in one pass).
#[derive(Clone, Copy)]
enum Acc<'a> {
    Store,
    Add,
    From(&'a [f64], f64),
}

/// `ga += g f'(x)` (or `=`, or from an alias's lanes: `acc`) over a chunk, one loop per function;
/// `g` may be one number for every lane; lanes of `g` are read times `gsign` (+-1, an
/// alias's sign).
#[inline]
fn adjoint_unary(
    op: ScalarOp,
    x: Lane<'_>,
    y: &[f64],
    g: Lane<'_>,
    gsign: f64,
    ga: &mut [f64],
    acc: Acc<'_>,
) {
    use ScalarOp::*;
    let Lane::S(x) = x else {
        // A unary step of a vector kernel reads a full-size value.
        return;
    };
    macro_rules! each {
        ($f:expr) => {
            match (g, acc) {
                // `g gsign` and `v s` are exact (`gsign` and `s` are +-1).
                (Lane::S(g), Acc::Store) => {
                    for (((d, &x), &y), &g) in ga.iter_mut().zip(x).zip(y).zip(g) {
                        *d = $f(x, y, g * gsign);
                    }
                }
                (Lane::S(g), Acc::Add) => {
                    for (((d, &x), &y), &g) in ga.iter_mut().zip(x).zip(y).zip(g) {
                        *d += $f(x, y, g * gsign);
                    }
                }
                (Lane::S(g), Acc::From(base, s)) => {
                    for ((((d, &x), &y), &g), &v) in ga.iter_mut().zip(x).zip(y).zip(g).zip(base) {
                        *d = v * s + $f(x, y, g * gsign);
                    }
                }
                (Lane::C(g), Acc::Store) => {
                    for ((d, &x), &y) in ga.iter_mut().zip(x).zip(y) {
                        *d = $f(x, y, g);
                    }
                }
                (Lane::C(g), Acc::Add) => {
                    for ((d, &x), &y) in ga.iter_mut().zip(x).zip(y) {
                        *d += $f(x, y, g);
                    }
                }
                (Lane::C(g), Acc::From(base, s)) => {
                    for (((d, &x), &y), &v) in ga.iter_mut().zip(x).zip(y).zip(base) {
                        *d = v * s + $f(x, y, g);
                    }
                }
            }
        };
    }
    match op {
        Sin => each!(|x: f64, _y: f64, g: f64| g * x.cos()),
        Cos => each!(|x: f64, _y: f64, g: f64| -g * x.sin()),
        Exp => each!(|_x: f64, y: f64, g: f64| g * y),
        Tanh => each!(|_x: f64, y: f64, g: f64| g * (1.0 - y * y)),
        Square => each!(|x: f64, _y: f64, g: f64| 2.0 * g * x),
        Neg => each!(|_x: f64, _y: f64, g: f64| -g),
        op => each!(|x: f64, y: f64, g: f64| op.unary_times(x, y, g)),
    }
}

/// `ga += g dy/da` (or, with `second`, `gb += g dy/db`; with `first`, `=` instead of
/// `+=`) over a chunk, one loop per function; `b_scalar`: b is a broadcast one-element
/// operand.
#[allow(clippy::too_many_arguments)]
#[inline]
fn adjoint_binary(
    op: ScalarOp,
    second: bool,
    a: &[f64],
    b: &[f64],
    y: &[f64],
    g: &[f64],
    acc: &mut [f64],
    b_scalar: bool,
    first: bool,
) {
    use ScalarOp::*;
    macro_rules! each {
        ($f:expr) => {
            if first {
                for ((((d, &a), &b), &y), &g) in acc.iter_mut().zip(a).zip(b).zip(y).zip(g) {
                    *d = $f(a, b, y, g);
                }
            } else {
                for ((((d, &a), &b), &y), &g) in acc.iter_mut().zip(a).zip(b).zip(y).zip(g) {
                    *d += $f(a, b, y, g);
                }
            }
        };
    }
    match (op, second) {
        (Add, _) | (Sub, false) => each!(|_a: f64, _b: f64, _y: f64, g: f64| g),
        (Sub, true) => each!(|_a: f64, _b: f64, _y: f64, g: f64| -g),
        (Mul, false) => each!(|_a: f64, b: f64, _y: f64, g: f64| g * b),
        (Mul, true) => each!(|a: f64, _b: f64, _y: f64, g: f64| g * a),
        (Div, false) if b_scalar => each!(|_a: f64, b: f64, _y: f64, g: f64| g * (1.0 / b)),
        (Div, false) => each!(|_a: f64, b: f64, _y: f64, g: f64| g / b),
        (Div, true) if b_scalar => each!(|_a: f64, b: f64, y: f64, g: f64| -(g * y) / b),
        (Div, true) => each!(|_a: f64, b: f64, y: f64, g: f64| -(g * y / b)),
        (op, false) => {
            each!(|a: f64, b: f64, y: f64, g: f64| op.binary_vjp(a, b, y, g, b_scalar).0)
        }
        (op, true) => each!(|a: f64, b: f64, y: f64, g: f64| op.binary_vjp(a, b, y, g, b_scalar).1),
    }
}
