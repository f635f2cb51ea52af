//! Reductions over a set of axes (empty = all), optionally keeping the reduced axes with
//! size 1: sum, mean, prod, norm (Euclidean), max, min, and smooth_max / smooth_min
//! (log-sum-exp with sharpness k).
//!
//! For a group G of input elements reduced into y:
//! - sum: y = Σ x, dy/dx_i = 1; mean: y = Σ x / |G|, dy/dx_i = 1/|G|;
//! - prod: y = Π x, dy/dx_i = Π_{j≠i} x_j (computed by prefix/suffix products, exact at zeros);
//! - norm: y = sqrt(Σ x²), dy/dx_i = x_i / y (0 when y = 0);
//! - max / min: dy/dx_i = 1 for the first extremal element, 0 elsewhere;
//! - smooth_max: y = m + ln Σ e^{k(x-m)} / k with m = max x, dy/dx_i = e^{k(x_i - y)};
//!   smooth_min(x) = -smooth_max(-x).

use crate::error::{GraphError, OpError};
use crate::graph::{Graph, Value};
use crate::operator::{
    DerivArgs, InputCotangents, Operator, OutputTangents, Saved, Uses, expect_arity,
};
use crate::ops::broadcast::Bcast;
use crate::ops::fused::ScalarOp;
use crate::registry::{Arity, Attr, AttrKind, AttrSpec, OpInfo, Registry};
use crate::shape::Shape;
use crate::tensor::Tensor;
use smallvec::smallvec;
use std::sync::Arc;

/// Accumulators of a [`LaneSum`]: four vector registers' worth, so that the additions of
/// consecutive elements do not wait for each other.
const SUM_LANES: usize = 16;

/// Elements per block of a [`LaneSum`]: a full sum adds each block of this many
/// consecutive elements on its own, then the blocks' accumulators in order, so that the
/// blocks of a long vector can be summed on several threads with the same result
/// (fused kernels do, [`crate::ops::fused`]). A multiple of the fused kernels' chunk.
pub(crate) const SUM_BLOCK: usize = 1 << 14;

/// A full sum in a fixed order that vectorizes and that several threads can share: in
/// each block of [`SUM_BLOCK`] elements, element `i` goes to accumulator `i mod 16` (each
/// starting at -0.0, the empty sum); each block's sixteen accumulators are added, lane by
/// lane and block after block, into sixteen totals, which are added pairwise at the end.
/// Adding a vector in consecutive pieces that each start at a multiple of 16 — as fused
/// kernels do, chunk by chunk — gives the same bits as adding it at once, and so does
/// summing its blocks apart and merging them in order ([`LaneSum::absorb`]), so a fused
/// `sum` equals the unfused one exactly, on any number of threads. (Several accumulators
/// also round less than one.) A vector of at most [`SUM_BLOCK`] elements is summed as
/// one block.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LaneSum {
    /// The current block's accumulators.
    cur: [f64; SUM_LANES],
    /// The totals of the blocks closed so far.
    done: [f64; SUM_LANES],
    /// Elements added so far.
    n: usize,
}

impl LaneSum {
    /// The empty sum.
    pub(crate) const fn new() -> Self {
        LaneSum {
            cur: [-0.0; SUM_LANES],
            done: [-0.0; SUM_LANES],
            n: 0,
        }
    }

    /// The sum of `x`.
    pub(crate) fn of(x: &[f64]) -> f64 {
        let mut s = LaneSum::new();
        s.add(x);
        s.total()
    }

    /// Closes the current block when it is full.
    #[inline]
    fn close_full(&mut self) {
        if self.n > 0 && self.n % SUM_BLOCK == 0 {
            for k in 0..SUM_LANES {
                self.done[k] += self.cur[k];
            }
            self.cur = [-0.0; SUM_LANES];
        }
    }

    /// Elements that fit in the current block.
    #[inline]
    fn room(&self) -> usize {
        SUM_BLOCK - self.n % SUM_BLOCK
    }

    /// Adds the next piece (it starts at a multiple of 16 unless it is the last).
    #[inline]
    pub(crate) fn add(&mut self, mut x: &[f64]) {
        while !x.is_empty() {
            let (head, rest) = x.split_at(self.room().min(x.len()));
            let mut it = head.chunks_exact(SUM_LANES);
            for c in &mut it {
                for k in 0..SUM_LANES {
                    self.cur[k] += c[k];
                }
            }
            for (k, &v) in it.remainder().iter().enumerate() {
                self.cur[k] += v;
            }
            self.n += head.len();
            self.close_full();
            x = rest;
        }
    }

    /// Adds `n` copies of `c` (a piece of a broadcast operand), as [`LaneSum::add`] would.
    pub(crate) fn add_copies(&mut self, c: f64, mut n: usize) {
        while n > 0 {
            let m = self.room().min(n);
            for k in 0..m {
                self.cur[k % SUM_LANES] += c;
            }
            self.n += m;
            self.close_full();
            n -= m;
        }
    }

    /// Merges the sum of the next block (or blocks' worth of elements: `other` must start
    /// where this sum ends, at a multiple of [`SUM_BLOCK`], and hold at most one block
    /// unless this sum is empty), exactly as adding its elements here would.
    pub(crate) fn absorb(&mut self, other: &LaneSum) {
        if self.n == 0 {
            *self = *other;
            return;
        }
        debug_assert!(self.n % SUM_BLOCK == 0 && other.n <= SUM_BLOCK);
        for k in 0..SUM_LANES {
            // A block of `other` is in `cur`, or (when it is full) in `done`, the other -0.0.
            self.done[k] += other.done[k] + other.cur[k];
        }
        self.n += other.n;
    }

    /// The sum so far.
    pub(crate) fn total(&self) -> f64 {
        let mut a = [0.0; SUM_LANES];
        for k in 0..SUM_LANES {
            a[k] = self.done[k] + self.cur[k];
        }
        let mut n = SUM_LANES;
        while n > 1 {
            n /= 2;
            for k in 0..n {
                a[k] = a[2 * k] + a[2 * k + 1];
            }
        }
        a[0]
    }
}

/// Which reduction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReduceKind {
    /// Σ x
    Sum,
    /// Σ x / n
    Mean,
    /// Π x
    Prod,
    /// sqrt(Σ x²)
    Norm,
    /// max x
    Max,
    /// min x
    Min,
    /// ln Σ e^{kx} / k
    SmoothMax,
    /// -ln Σ e^{-kx} / k
    SmoothMin,
}

const ALL: [(ReduceKind, &str, &str); 8] = [
    (ReduceKind::Sum, "sum", "sum over axes"),
    (ReduceKind::Mean, "mean", "mean over axes"),
    (ReduceKind::Prod, "prod", "product over axes"),
    (ReduceKind::Norm, "norm", "Euclidean norm over axes"),
    (ReduceKind::Max, "max_reduce", "maximum over axes"),
    (ReduceKind::Min, "min_reduce", "minimum over axes"),
    (
        ReduceKind::SmoothMax,
        "smooth_max_reduce",
        "log-sum-exp smooth maximum over axes",
    ),
    (
        ReduceKind::SmoothMin,
        "smooth_min_reduce",
        "log-sum-exp smooth minimum over axes",
    ),
];

/// A reduction over axes.
#[derive(Clone, Debug, PartialEq)]
pub struct Reduce {
    kind: ReduceKind,
    axes: Vec<i64>,
    keepdims: bool,
    k: f64,
}

impl Reduce {
    /// A reduction over `axes` (negative counts from the end; empty means all axes).
    pub fn new(kind: ReduceKind, axes: &[i64], keepdims: bool, k: f64) -> Self {
        Reduce {
            kind,
            axes: axes.to_vec(),
            keepdims,
            k,
        }
    }

    /// Which axes of an input of shape `s` are reduced.
    fn reduced(&self, s: &Shape) -> Result<Vec<bool>, OpError> {
        let mut red = vec![self.axes.is_empty(); s.rank()];
        for &a in &self.axes {
            let i = s.axis(a).ok_or_else(|| {
                OpError::shape(
                    self.name(),
                    &[s],
                    format!("axis {a} is out of range for rank {}", s.rank()),
                )
            })?;
            if red[i] {
                return Err(OpError::invalid(
                    self.name(),
                    format!("axis {a} is listed twice"),
                ));
            }
            red[i] = true;
        }
        Ok(red)
    }

    /// The input shape with reduced axes set to 1.
    fn kept_shape(&self, s: &Shape) -> Result<Shape, OpError> {
        let red = self.reduced(s)?;
        Ok(Shape::from(
            s.dims()
                .iter()
                .zip(&red)
                .map(|(&d, &r)| if r { 1 } else { d })
                .collect::<Vec<_>>(),
        ))
    }

    /// Index map: for each input element `i`, `ia` is its group (output element).
    fn groups(&self, s: &Shape) -> Result<(Bcast, usize), OpError> {
        let kept = self.kept_shape(s)?;
        let n = kept.numel();
        Ok((Bcast::new(&kept, &kept, s), n))
    }

    /// Element indices of every group, for prod and the extremal reductions.
    fn members(&self, s: &Shape) -> Result<Vec<Vec<usize>>, OpError> {
        let (bc, n) = self.groups(s)?;
        let mut m = vec![Vec::new(); n];
        bc.for_each(|i, g, _| m[g].push(i));
        Ok(m)
    }
}

impl Operator for Reduce {
    fn name(&self) -> &str {
        ALL.iter()
            .find(|(k, _, _)| *k == self.kind)
            .map_or("reduce", |e| e.1)
    }

    fn output_shapes(&self, inputs: &[&Shape]) -> Result<Vec<Shape>, OpError> {
        expect_arity(self.name(), inputs, 1)?;
        if matches!(self.kind, ReduceKind::SmoothMax | ReduceKind::SmoothMin)
            && (self.k.is_nan() || self.k <= 0.0)
        {
            return Err(OpError::invalid(
                self.name(),
                format!("sharpness k must be positive, got {}", self.k),
            ));
        }
        let s = inputs[0];
        let red = self.reduced(s)?;
        if s.numel() == 0
            && matches!(
                self.kind,
                ReduceKind::Max
                    | ReduceKind::Min
                    | ReduceKind::SmoothMax
                    | ReduceKind::SmoothMin
                    | ReduceKind::Mean
            )
        {
            return Err(OpError::shape(
                self.name(),
                &[s],
                "cannot reduce an empty tensor",
            ));
        }
        let dims: Vec<usize> = s
            .dims()
            .iter()
            .zip(&red)
            .filter_map(|(&d, &r)| match (r, self.keepdims) {
                (false, _) => Some(d),
                (true, true) => Some(1),
                (true, false) => None,
            })
            .collect();
        Ok(vec![Shape::from(dims)])
    }

    fn forward(
        &self,
        inputs: &[&Tensor],
        outputs: &mut [Tensor],
        _save: bool,
    ) -> Result<Saved, OpError> {
        use ReduceKind::*;
        let x = inputs[0].data();
        if outputs[0].numel() == 1 && matches!(self.kind, Sum | Mean) {
            // Full reduction: a straight sum (no index map needed).
            let count = x.len().max(1) as f64;
            outputs[0].data_mut()[0] = LaneSum::of(x) / if self.kind == Mean { count } else { 1.0 };
            return Ok(None);
        }
        let (bc, n) = self.groups(inputs[0].shape())?;
        let y = outputs[0].data_mut();
        let count = (x.len() / n.max(1)) as f64;
        match self.kind {
            Sum | Mean => {
                y.fill(0.0);
                bc.for_each(|i, g, _| y[g] += x[i]);
                if self.kind == Mean {
                    y.iter_mut().for_each(|v| *v /= count);
                }
            }
            Prod => {
                y.fill(1.0);
                bc.for_each(|i, g, _| y[g] *= x[i]);
            }
            Norm => {
                y.fill(0.0);
                bc.for_each(|i, g, _| y[g] += x[i] * x[i]);
                y.iter_mut().for_each(|v| *v = v.sqrt());
            }
            Max => {
                y.fill(f64::NEG_INFINITY);
                bc.for_each(|i, g, _| y[g] = y[g].max(x[i]));
            }
            Min => {
                y.fill(f64::INFINITY);
                bc.for_each(|i, g, _| y[g] = y[g].min(x[i]));
            }
            SmoothMax | SmoothMin => {
                let k = if self.kind == SmoothMax {
                    self.k
                } else {
                    -self.k
                };
                // m = the (signed) extremum, for stability.
                let mut m = vec![f64::NEG_INFINITY; n];
                bc.for_each(|i, g, _| m[g] = m[g].max(k * x[i]));
                y.fill(0.0);
                bc.for_each(|i, g, _| y[g] += (k * x[i] - m[g]).exp());
                for (v, m) in y.iter_mut().zip(&m) {
                    *v = (m + v.ln()) / k;
                }
            }
        }
        Ok(None)
    }

    fn uses(&self, _wanted: &[bool]) -> Uses {
        match self.kind {
            ReduceKind::Sum | ReduceKind::Mean => Uses::NONE,
            ReduceKind::Prod => Uses::INPUTS,
            _ => Uses::ALL,
        }
    }

    fn vjp(
        &self,
        args: &DerivArgs<'_>,
        cot: &mut [Tensor],
        _wanted: &[bool],
    ) -> Result<InputCotangents, OpError> {
        let s = args.input_shape(0);
        let g = cot[0].data();
        // Every element is written below.
        let mut t = args.uninit(s);
        let gx = t.data_mut();
        let w = self.weights(args)?;
        if let (Weights::Uniform(c), 1) = (&w, args.output_shape(0).numel()) {
            gx.fill(c * g[0]);
            return Ok(smallvec![Some(t)]);
        }
        let (bc, _) = self.groups(s)?;
        match w {
            Weights::Uniform(c) => bc.for_each(|i, grp, _| gx[i] = c * g[grp]),
            Weights::Each(w) => bc.for_each(|i, grp, _| gx[i] = w[i] * g[grp]),
        }
        Ok(smallvec![Some(t)])
    }

    fn jvp(
        &self,
        args: &DerivArgs<'_>,
        tan: &[Option<&Tensor>],
    ) -> Result<OutputTangents, OpError> {
        let so = args.output_shape(0);
        let mut out = vec![0.0; so.numel()];
        if let Some(t) = tan[0] {
            let t = t.data();
            let (bc, _) = self.groups(args.input_shape(0))?;
            match self.weights(args)? {
                Weights::Uniform(c) => bc.for_each(|i, grp, _| out[grp] += c * t[i]),
                Weights::Each(w) => bc.for_each(|i, grp, _| out[grp] += w[i] * t[i]),
            }
        }
        Ok(smallvec![Tensor::new(so.clone(), out)?])
    }

    fn has_jvp(&self) -> bool {
        true
    }

    fn fusable(&self) -> Option<ScalarOp> {
        // A sum over axes; the fusion pass fuses only full sums (one-element results).
        (self.kind == ReduceKind::Sum).then_some(ScalarOp::Sum)
    }

    fn cse_key(&self) -> Option<String> {
        Some(format!("{self:?}"))
    }
}

/// dy_group / dx_i for every input element.
enum Weights {
    Uniform(f64),
    Each(Vec<f64>),
}

impl Reduce {
    fn weights(&self, args: &DerivArgs<'_>) -> Result<Weights, OpError> {
        use ReduceKind::*;
        let s = args.input_shape(0);
        if matches!(self.kind, Sum | Mean) {
            let n = args.output_shape(0).numel();
            return Ok(Weights::Uniform(if self.kind == Sum {
                1.0
            } else {
                n as f64 / s.numel() as f64
            }));
        }
        let (bc, n) = self.groups(s)?;
        Ok(match self.kind {
            // (Returned above without the index map; kept for completeness.)
            Sum => Weights::Uniform(1.0),
            Mean => Weights::Uniform(n as f64 / s.numel() as f64),
            Prod => {
                let x = args.input(0)?.data();
                let mut w = vec![0.0; x.len()];
                for members in self.members(s)? {
                    let mut prefix = 1.0;
                    for &i in &members {
                        w[i] = prefix;
                        prefix *= x[i];
                    }
                    let mut suffix = 1.0;
                    for &i in members.iter().rev() {
                        w[i] *= suffix;
                        suffix *= x[i];
                    }
                }
                Weights::Each(w)
            }
            Norm => {
                let (x, y) = (args.input(0)?.data(), args.output(0)?.data());
                let mut w = vec![0.0; x.len()];
                bc.for_each(|i, g, _| w[i] = if y[g] == 0.0 { 0.0 } else { x[i] / y[g] });
                Weights::Each(w)
            }
            Max | Min => {
                let (x, y) = (args.input(0)?.data(), args.output(0)?.data());
                let mut w = vec![0.0; x.len()];
                let mut taken = vec![false; n];
                bc.for_each(|i, g, _| {
                    if !taken[g] && x[i] == y[g] {
                        taken[g] = true;
                        w[i] = 1.0;
                    }
                });
                Weights::Each(w)
            }
            SmoothMax | SmoothMin => {
                let k = if self.kind == SmoothMax {
                    self.k
                } else {
                    -self.k
                };
                let (x, y) = (args.input(0)?.data(), args.output(0)?.data());
                let mut w = vec![0.0; x.len()];
                bc.for_each(|i, g, _| w[i] = (k * (x[i] - y[g])).exp());
                Weights::Each(w)
            }
        })
    }
}

pub(crate) fn register(r: &mut Registry) {
    for (kind, name, summary) in ALL {
        let smooth = matches!(kind, ReduceKind::SmoothMax | ReduceKind::SmoothMin);
        let mut attrs = vec![
            AttrSpec::optional("axes", AttrKind::Ints, Attr::Ints(vec![])),
            AttrSpec::optional("keepdims", AttrKind::Bool, Attr::Bool(false)),
        ];
        if smooth {
            attrs.push(AttrSpec::optional("k", AttrKind::Float, Attr::Float(10.0)));
        }
        r.register(OpInfo::new(
            name,
            summary,
            Arity::Fixed(vec!["x"]),
            attrs,
            move |a| {
                let k = if smooth { a.float(name, "k")? } else { 0.0 };
                if smooth && k <= 0.0 {
                    return Err(OpError::invalid(
                        name,
                        format!("sharpness k must be positive, got {k}"),
                    ));
                }
                Ok(Arc::new(Reduce::new(
                    kind,
                    &a.ints(name, "axes")?,
                    a.bool(name, "keepdims")?,
                    k,
                )) as Arc<dyn Operator>)
            },
        ))
        .expect("primitive names are unique");
    }
}

macro_rules! reduce_methods {
    ($($method:ident => $kind:ident),* $(,)?) => {
        impl Graph {
            $(
                #[doc = concat!("`", stringify!($method), "` over `axes` (empty = all), keeping them as size 1 with `keepdims`.")]
                pub fn $method(&mut self, x: Value, axes: &[i64], keepdims: bool) -> Result<Value, GraphError> {
                    self.apply1(Arc::new(Reduce::new(ReduceKind::$kind, axes, keepdims, 0.0)), &[x])
                }
            )*
        }
    };
}

reduce_methods!(sum => Sum, mean => Mean, prod => Prod, norm => Norm, max_reduce => Max, min_reduce => Min);

impl Graph {
    /// Log-sum-exp smooth minimum over `axes` with sharpness `k`.
    pub fn smooth_min_reduce(
        &mut self,
        x: Value,
        axes: &[i64],
        keepdims: bool,
        k: f64,
    ) -> Result<Value, GraphError> {
        self.apply1(
            Arc::new(Reduce::new(ReduceKind::SmoothMin, axes, keepdims, k)),
            &[x],
        )
    }

    /// Log-sum-exp smooth maximum over `axes` with sharpness `k`.
    pub fn smooth_max_reduce(
        &mut self,
        x: Value,
        axes: &[i64],
        keepdims: bool,
        k: f64,
    ) -> Result<Value, GraphError> {
        self.apply1(
            Arc::new(Reduce::new(ReduceKind::SmoothMax, axes, keepdims, k)),
            &[x],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::Rng;
    use crate::ops::tests::check_op;

    fn run(op: &Reduce, x: &Tensor) -> Tensor {
        crate::ops::tests::forward(op, &[x])
    }

    /// The sum's order: sixteen lanes per block of `SUM_BLOCK`, the blocks' lanes added in
    /// order, the lanes pairwise. Written out plainly, as the reference.
    fn blocked_reference(x: &[f64]) -> f64 {
        let mut done = [-0.0; SUM_LANES];
        for block in x.chunks(SUM_BLOCK) {
            let mut cur = [-0.0; SUM_LANES];
            for (i, &v) in block.iter().enumerate() {
                cur[i % SUM_LANES] += v;
            }
            for k in 0..SUM_LANES {
                done[k] += cur[k];
            }
        }
        let mut n = SUM_LANES;
        while n > 1 {
            n /= 2;
            for k in 0..n {
                done[k] = done[2 * k] + done[2 * k + 1];
            }
        }
        done[0]
    }

    #[test]
    fn a_full_sum_has_the_same_bits_however_it_is_cut() {
        let mut rng = Rng::new(41);
        for n in [
            0,
            1,
            15,
            17,
            256,
            SUM_BLOCK - 3,
            SUM_BLOCK,
            3 * SUM_BLOCK + 700,
        ] {
            // Values of mixed magnitudes, so that the order of additions shows in the bits.
            let x: Vec<f64> = (0..n)
                .map(|i| rng.uniform(-1.0, 1.0) * if i % 7 == 0 { 1e8 } else { 1.0 })
                .collect();
            let want = blocked_reference(&x);
            let at_once = LaneSum::of(&x);
            assert_eq!(at_once.to_bits(), want.to_bits(), "n = {n}: at once");
            // Chunk by chunk, as a fused kernel adds.
            let mut s = LaneSum::new();
            x.chunks(256).for_each(|c| s.add(c));
            assert_eq!(s.total().to_bits(), want.to_bits(), "n = {n}: by chunks");
            // Block by block apart, merged in order, as a kernel's parts do.
            let mut m = LaneSum::new();
            for b in x.chunks(SUM_BLOCK) {
                let mut t = LaneSum::new();
                b.chunks(256).for_each(|c| t.add(c));
                m.absorb(&t);
            }
            assert_eq!(m.total().to_bits(), want.to_bits(), "n = {n}: by blocks");
            // Copies of one number, as a broadcast operand adds.
            let mut c = LaneSum::new();
            c.add_copies(0.1, n);
            assert_eq!(
                c.total().to_bits(),
                blocked_reference(&vec![0.1; n]).to_bits(),
                "n = {n}: copies"
            );
        }
    }

    #[test]
    fn closed_form_values() {
        let x = Tensor::matrix(&[&[1.0, -2.0, 3.0], &[4.0, 5.0, -6.0]]).unwrap();
        let r = |k, axes: &[i64], keep| run(&Reduce::new(k, axes, keep, 0.0), &x);
        assert_eq!(r(ReduceKind::Sum, &[], false).data(), &[5.0]);
        assert_eq!(r(ReduceKind::Sum, &[0], false).data(), &[5.0, 3.0, -3.0]);
        assert_eq!(r(ReduceKind::Sum, &[-1], true).dims(), &[2, 1]);
        assert_eq!(r(ReduceKind::Mean, &[1], false).data(), &[2.0 / 3.0, 1.0]);
        assert_eq!(r(ReduceKind::Prod, &[1], false).data(), &[-6.0, -120.0]);
        assert_eq!(r(ReduceKind::Max, &[0], false).data(), &[4.0, 5.0, 3.0]);
        assert_eq!(r(ReduceKind::Min, &[], false).data(), &[-6.0]);
        assert!((r(ReduceKind::Norm, &[], false).data()[0] - 91f64.sqrt()).abs() < 1e-14);
    }

    #[test]
    fn every_reduction_passes_the_derivative_check() {
        let mut rng = Rng::new(3);
        let cases: [(&[usize], &[i64], bool); 4] = [
            (&[5], &[], false),
            (&[3, 4], &[0], false),
            (&[3, 4], &[-1], true),
            (&[2, 3, 2], &[0, 2], false),
        ];
        for (kind, name, _) in ALL {
            for (shape, axes, keep) in cases {
                let x = rng.tensor(shape, -2.0, 2.0);
                check_op(
                    Arc::new(Reduce::new(kind, axes, keep, 4.0)),
                    &[x],
                    &format!("{name} {shape:?} {axes:?}"),
                );
            }
        }
    }

    #[test]
    fn prod_derivative_is_exact_at_zero() {
        let x = Tensor::vector(&[0.0, 2.0, 3.0]);
        check_op(
            Arc::new(Reduce::new(ReduceKind::Prod, &[], false, 0.0)),
            &[x],
            "prod at 0",
        );
    }

    #[test]
    fn bad_axes_are_errors() {
        let op = Reduce::new(ReduceKind::Sum, &[2], false, 0.0);
        let e = op.output_shapes(&[&Shape::new(&[3, 4])]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "sum: incompatible shapes [3, 4]: axis 2 is out of range for rank 2"
        );
        let op = Reduce::new(ReduceKind::Sum, &[0, -2], false, 0.0);
        assert!(op.output_shapes(&[&Shape::new(&[3, 4])]).is_err());
    }
}
