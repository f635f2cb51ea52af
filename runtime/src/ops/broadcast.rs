//! Broadcasting index maps shared by the elementwise and reduction operators: for every
//! element of a (larger) output shape, the offset of the element of a (smaller) operand
//! that broadcasts onto it.

use crate::shape::Shape;
use smallvec::SmallVec;

/// Maps a row-major index of `out` to offsets in operands `a` and `b`, whose shapes
/// broadcast to `out`.
#[derive(Clone, Debug)]
pub(crate) struct Bcast {
    dims: SmallVec<[usize; 4]>,
    sa: SmallVec<[usize; 4]>,
    sb: SmallVec<[usize; 4]>,
    /// Both operands have the output shape.
    pub(crate) same: bool,
    pub(crate) a_scalar: bool,
    pub(crate) b_scalar: bool,
    pub(crate) n: usize,
    /// One operand has the output shape and the other one element (strides unused).
    scalar_side: bool,
}

/// Strides of `s` aligned to the trailing dimensions of `out`, 0 where `s` broadcasts.
fn aligned_strides(s: &Shape, out: &Shape) -> SmallVec<[usize; 4]> {
    let r = out.rank();
    let st = s.strides();
    let mut res: SmallVec<[usize; 4]> = SmallVec::from_elem(0, r);
    for i in 0..s.rank() {
        let oi = r - s.rank() + i;
        res[oi] = if s.dim(i) == 1 { 0 } else { st[i] };
    }
    res
}

impl Bcast {
    /// The map for operands `a`, `b` broadcasting to `out`.
    pub(crate) fn new(a: &Shape, b: &Shape, out: &Shape) -> Self {
        let (same_a, same_b) = (a == out, b == out);
        if (same_a && (same_b || b.numel() == 1)) || (same_b && a.numel() == 1) {
            // Fast paths that never consult the strides.
            return Bcast {
                dims: SmallVec::new(),
                sa: SmallVec::new(),
                sb: SmallVec::new(),
                same: same_a && same_b,
                a_scalar: a.numel() == 1,
                b_scalar: b.numel() == 1,
                n: out.numel(),
                scalar_side: true,
            };
        }
        Bcast {
            scalar_side: false,
            dims: SmallVec::from_slice(out.dims()),
            sa: aligned_strides(a, out),
            sb: aligned_strides(b, out),
            same: a == out && b == out,
            a_scalar: a.numel() == 1,
            b_scalar: b.numel() == 1,
            n: out.numel(),
        }
    }

    /// Calls `f(i, ia, ib)` for every output index `i` in order.
    #[inline]
    pub(crate) fn for_each(&self, mut f: impl FnMut(usize, usize, usize)) {
        if self.same {
            for i in 0..self.n {
                f(i, i, i);
            }
            return;
        }
        if self.n == 0 {
            return;
        }
        if self.scalar_side {
            let (ka, kb) = (usize::from(!self.a_scalar), usize::from(!self.b_scalar));
            for i in 0..self.n {
                f(i, i * ka, i * kb);
            }
            return;
        }
        let r = self.dims.len();
        if r == 0 {
            f(0, 0, 0);
            return;
        }
        let mut idx: SmallVec<[usize; 4]> = SmallVec::from_elem(0, r);
        let (mut ia, mut ib) = (0usize, 0usize);
        let last = r - 1;
        let (la, lb, ld) = (self.sa[last], self.sb[last], self.dims[last]);
        let mut i = 0;
        loop {
            for j in 0..ld {
                f(i, ia + j * la, ib + j * lb);
                i += 1;
            }
            // Advance the odometer over the leading dimensions.
            let mut d = last;
            loop {
                if d == 0 {
                    return;
                }
                d -= 1;
                idx[d] += 1;
                ia += self.sa[d];
                ib += self.sb[d];
                if idx[d] < self.dims[d] {
                    break;
                }
                ia -= self.sa[d] * idx[d];
                ib -= self.sb[d] * idx[d];
                idx[d] = 0;
            }
        }
    }
}

/// Sums `g` (shape `out`) down to shape `target`, which broadcasts to `out`.
pub(crate) fn sum_to(g: &[f64], out: &Shape, target: &Shape) -> Vec<f64> {
    if out == target {
        return g.to_vec();
    }
    let mut r = vec![0.0; target.numel()];
    let bc = Bcast::new(target, target, out);
    bc.for_each(|i, ia, _| r[ia] += g[i]);
    r
}

/// Broadcasts `x` (shape `from`) up to shape `out`.
pub(crate) fn expand(x: &[f64], from: &Shape, out: &Shape) -> Vec<f64> {
    if from == out {
        return x.to_vec();
    }
    let mut r = vec![0.0; out.numel()];
    let bc = Bcast::new(from, from, out);
    bc.for_each(|i, ia, _| r[i] = x[ia]);
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_broadcast_offsets() {
        let a = Shape::new(&[2, 1]);
        let b = Shape::new(&[3]);
        let out = Shape::new(&[2, 3]);
        let bc = Bcast::new(&a, &b, &out);
        let mut seen = Vec::new();
        bc.for_each(|i, ia, ib| seen.push((i, ia, ib)));
        assert_eq!(
            seen,
            vec![
                (0, 0, 0),
                (1, 0, 1),
                (2, 0, 2),
                (3, 1, 0),
                (4, 1, 1),
                (5, 1, 2)
            ]
        );
        assert_eq!(
            sum_to(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &out, &b),
            vec![5.0, 7.0, 9.0]
        );
        assert_eq!(
            expand(&[1.0, 2.0], &a, &out),
            vec![1.0, 1.0, 1.0, 2.0, 2.0, 2.0]
        );
    }
}
