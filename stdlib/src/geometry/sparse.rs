//! The sparse linear maps of the geometry library: `Y = B X`, where each row of `B` holds
//! the few nonzero B-spline basis weights of one point and `X` holds one control point
//! per row (`width` coordinates each). The transpose is stored too, so that both the map
//! and its adjoint `X̄ = Bᵀ Ȳ` are row-by-row gathers: each output row is computed by one
//! thread in a fixed order, so results do not depend on the thread count.

use rayon::prelude::*;

/// Rows per parallel task, and the work (nonzeros times width) below which the products
/// run on the calling thread.
const ROWS_PER_TASK: usize = 512;
const PARALLEL_WORK: usize = 1 << 17;

/// A compressed sparse row matrix.
#[derive(Clone, Debug, PartialEq)]
struct Csr {
    rows: usize,
    cols: usize,
    row_ptr: Vec<usize>,
    col_idx: Vec<u32>,
    vals: Vec<f64>,
}

impl Csr {
    fn transpose(&self) -> Csr {
        let mut count = vec![0usize; self.cols + 1];
        for &c in &self.col_idx {
            count[c as usize + 1] += 1;
        }
        for i in 0..self.cols {
            count[i + 1] += count[i];
        }
        let row_ptr = count.clone();
        let mut next = count;
        let mut col_idx = vec![0u32; self.col_idx.len()];
        let mut vals = vec![0.0; self.vals.len()];
        // Rows of the transpose list the original rows in increasing order.
        for r in 0..self.rows {
            for k in self.row_ptr[r]..self.row_ptr[r + 1] {
                let c = self.col_idx[k] as usize;
                col_idx[next[c]] = r as u32;
                vals[next[c]] = self.vals[k];
                next[c] += 1;
            }
        }
        Csr {
            rows: self.cols,
            cols: self.rows,
            row_ptr,
            col_idx,
            vals,
        }
    }

    /// `y[r, :] = sum_k vals[k] x[col_idx[k], :]` (`y` is overwritten).
    fn gather(&self, x: &[f64], width: usize, y: &mut [f64]) {
        debug_assert_eq!(x.len(), self.cols * width);
        debug_assert_eq!(y.len(), self.rows * width);
        let work = self.vals.len() * width;
        let rows = |r0: usize, out: &mut [f64]| {
            if width == 3 {
                // Points in 3D: the sums stay in registers.
                for (i, yr) in out.chunks_exact_mut(3).enumerate() {
                    let r = r0 + i;
                    let (a, b) = (self.row_ptr[r], self.row_ptr[r + 1]);
                    let mut acc = [0.0f64; 3];
                    for (&c, &w) in self.col_idx[a..b].iter().zip(&self.vals[a..b]) {
                        let c = c as usize * 3;
                        let xc = &x[c..c + 3];
                        acc[0] += w * xc[0];
                        acc[1] += w * xc[1];
                        acc[2] += w * xc[2];
                    }
                    yr.copy_from_slice(&acc);
                }
                return;
            }
            for (i, yr) in out.chunks_exact_mut(width).enumerate() {
                let r = r0 + i;
                yr.fill(0.0);
                for k in self.row_ptr[r]..self.row_ptr[r + 1] {
                    let w = self.vals[k];
                    let c = self.col_idx[k] as usize * width;
                    for (o, &xv) in yr.iter_mut().zip(&x[c..c + width]) {
                        *o += w * xv;
                    }
                }
            }
        };
        if work < PARALLEL_WORK || width == 0 {
            rows(0, y);
        } else {
            y.par_chunks_mut(ROWS_PER_TASK * width)
                .enumerate()
                .for_each(|(t, chunk)| rows(t * ROWS_PER_TASK, chunk));
        }
    }
}

/// A sparse matrix of basis weights with its transpose (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct BasisMatrix {
    fwd: Csr,
    adj: Csr,
}

impl BasisMatrix {
    /// From CSR arrays (`row_ptr` has `rows + 1` entries; column indices below `cols`).
    pub fn from_csr(
        rows: usize,
        cols: usize,
        row_ptr: Vec<usize>,
        col_idx: Vec<u32>,
        vals: Vec<f64>,
    ) -> Self {
        assert_eq!(row_ptr.len(), rows + 1);
        assert_eq!(col_idx.len(), vals.len());
        assert!(col_idx.iter().all(|&c| (c as usize) < cols));
        let fwd = Csr {
            rows,
            cols,
            row_ptr,
            col_idx,
            vals,
        };
        let adj = fwd.transpose();
        BasisMatrix { fwd, adj }
    }

    /// Rows (points).
    pub fn rows(&self) -> usize {
        self.fwd.rows
    }

    /// Columns (control points).
    pub fn cols(&self) -> usize {
        self.fwd.cols
    }

    /// Stored nonzeros.
    pub fn nnz(&self) -> usize {
        self.fwd.vals.len()
    }

    /// Row `r` as (column indices, weights).
    pub fn row(&self, r: usize) -> (&[u32], &[f64]) {
        let a = self.fwd.row_ptr[r];
        let b = self.fwd.row_ptr[r + 1];
        (&self.fwd.col_idx[a..b], &self.fwd.vals[a..b])
    }

    /// `y = B x`, with `width` numbers per row of `x` and `y` (`y` is overwritten).
    pub fn apply(&self, x: &[f64], width: usize, y: &mut [f64]) {
        self.fwd.gather(x, width, y);
    }

    /// `x̄ = Bᵀ ȳ` (`x̄` is overwritten).
    pub fn apply_transpose(&self, y: &[f64], width: usize, x: &mut [f64]) {
        self.adj.gather(y, width, x);
    }

    /// The lower triangle of the Gram matrix `Bᵀ B` (`cols x cols`), column by column:
    /// `(row, col, value)` with `row >= col`, rows increasing within a column.
    pub fn gram_lower(&self) -> Vec<(usize, usize, f64)> {
        let n = self.cols();
        let mut acc = vec![0.0; n];
        let mut mark = vec![false; n];
        let mut touched: Vec<usize> = Vec::new();
        let mut out = Vec::new();
        for a in 0..n {
            let (ra, wa) = (
                &self.adj.col_idx[self.adj.row_ptr[a]..self.adj.row_ptr[a + 1]],
                &self.adj.vals[self.adj.row_ptr[a]..self.adj.row_ptr[a + 1]],
            );
            for (&r, &w) in ra.iter().zip(wa) {
                let (cb, wb) = self.row(r as usize);
                for (&b, &w2) in cb.iter().zip(wb) {
                    let b = b as usize;
                    if b < a {
                        continue;
                    }
                    if !mark[b] {
                        mark[b] = true;
                        touched.push(b);
                    }
                    acc[b] += w * w2;
                }
            }
            touched.sort_unstable();
            for &b in &touched {
                out.push((b, a, acc[b]));
                acc[b] = 0.0;
                mark[b] = false;
            }
            touched.clear();
        }
        out
    }

    /// The dense matrix (for tests and small problems), row-major.
    pub fn to_dense(&self) -> Vec<f64> {
        let mut d = vec![0.0; self.rows() * self.cols()];
        for r in 0..self.rows() {
            let (c, v) = self.row(r);
            for (&c, &v) in c.iter().zip(v) {
                d[r * self.cols() + c as usize] += v;
            }
        }
        d
    }

    /// The product `self * other` (for composing maps, e.g. an FFD embedding followed by
    /// an evaluation).
    pub fn matmul(&self, other: &BasisMatrix) -> BasisMatrix {
        assert_eq!(self.cols(), other.rows());
        let n = other.cols();
        let mut acc = vec![0.0; n];
        let mut mark = vec![false; n];
        let mut touched: Vec<u32> = Vec::new();
        let mut row_ptr = vec![0];
        let mut col_idx = Vec::new();
        let mut vals = Vec::new();
        for r in 0..self.rows() {
            let (c1, v1) = self.row(r);
            for (&k, &a) in c1.iter().zip(v1) {
                let (c2, v2) = other.row(k as usize);
                for (&j, &b) in c2.iter().zip(v2) {
                    if !mark[j as usize] {
                        mark[j as usize] = true;
                        touched.push(j);
                    }
                    acc[j as usize] += a * b;
                }
            }
            touched.sort_unstable();
            for &j in &touched {
                col_idx.push(j);
                vals.push(acc[j as usize]);
                acc[j as usize] = 0.0;
                mark[j as usize] = false;
            }
            touched.clear();
            row_ptr.push(col_idx.len());
        }
        BasisMatrix::from_csr(self.rows(), n, row_ptr, col_idx, vals)
    }
}

/// A fixed linear map `Y = B X` between row-major arrays with `width` numbers per row,
/// with its transpose: what the linear geometry operators apply.
pub trait LinearKernel: Send + Sync + std::fmt::Debug {
    /// Rows of `Y` (points).
    fn rows(&self) -> usize;
    /// Rows of `X` (control points).
    fn cols(&self) -> usize;
    /// Stored weights.
    fn nnz(&self) -> usize;
    /// `y = B x` (`y` overwritten).
    fn apply(&self, x: &[f64], width: usize, y: &mut [f64]);
    /// `x̄ = Bᵀ ȳ` (`x̄` overwritten).
    fn apply_transpose(&self, y: &[f64], width: usize, x: &mut [f64]);
}

impl LinearKernel for BasisMatrix {
    fn rows(&self) -> usize {
        BasisMatrix::rows(self)
    }
    fn cols(&self) -> usize {
        BasisMatrix::cols(self)
    }
    fn nnz(&self) -> usize {
        BasisMatrix::nnz(self)
    }
    fn apply(&self, x: &[f64], width: usize, y: &mut [f64]) {
        BasisMatrix::apply(self, x, width, y);
    }
    fn apply_transpose(&self, y: &[f64], width: usize, x: &mut [f64]) {
        BasisMatrix::apply_transpose(self, y, width, x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use eel_runtime::check::Rng;

    fn random(rng: &mut Rng, rows: usize, cols: usize, per_row: usize) -> BasisMatrix {
        let mut row_ptr = vec![0];
        let mut c = Vec::new();
        let mut v = Vec::new();
        for _ in 0..rows {
            for _ in 0..per_row {
                c.push((rng.next_u64() % cols as u64) as u32);
                v.push(rng.uniform(-1.0, 1.0));
            }
            row_ptr.push(c.len());
        }
        BasisMatrix::from_csr(rows, cols, row_ptr, c, v)
    }

    #[test]
    fn products_match_the_dense_matrix_serial_and_parallel() {
        let mut rng = Rng::new(1);
        for (rows, cols, per, width) in [(7, 5, 3, 2), (20_000, 900, 27, 3)] {
            let b = random(&mut rng, rows, cols, per);
            let d = b.to_dense();
            let x: Vec<f64> = (0..cols * width).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let mut y = vec![f64::NAN; rows * width];
            b.apply(&x, width, &mut y);
            let ybar: Vec<f64> = (0..rows * width).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let mut xbar = vec![f64::NAN; cols * width];
            b.apply_transpose(&ybar, width, &mut xbar);
            for r in (0..rows).step_by(97) {
                for k in 0..width {
                    let e: f64 = (0..cols).map(|c| d[r * cols + c] * x[c * width + k]).sum();
                    assert!((e - y[r * width + k]).abs() < 1e-12);
                }
            }
            for c in (0..cols).step_by(7) {
                for k in 0..width {
                    let e: f64 = (0..rows)
                        .map(|r| d[r * cols + c] * ybar[r * width + k])
                        .sum();
                    assert!((e - xbar[c * width + k]).abs() < 1e-10);
                }
            }
            // The dot-product identity <B x, ȳ> = <x, Bᵀ ȳ>.
            let l: f64 = y.iter().zip(&ybar).map(|(a, b)| a * b).sum();
            let r: f64 = x.iter().zip(&xbar).map(|(a, b)| a * b).sum();
            assert!((l - r).abs() <= 1e-12 * l.abs().max(1.0));
        }
    }

    #[test]
    fn gram_matrix_lower_triangle() {
        let mut rng = Rng::new(3);
        let a = random(&mut rng, 12, 5, 3);
        let d = a.to_dense();
        let g = a.gram_lower();
        let mut dense = [0.0; 25];
        for &(r, c, v) in &g {
            assert!(r >= c);
            dense[r * 5 + c] = v;
        }
        for i in 0..5 {
            for j in 0..=i {
                let e: f64 = (0..12).map(|k| d[k * 5 + i] * d[k * 5 + j]).sum();
                assert!((e - dense[i * 5 + j]).abs() < 1e-13);
            }
        }
    }

    #[test]
    fn products_compose() {
        let mut rng = Rng::new(2);
        let a = random(&mut rng, 9, 6, 3);
        let b = random(&mut rng, 6, 4, 2);
        let ab = a.matmul(&b);
        let (da, db, dab) = (a.to_dense(), b.to_dense(), ab.to_dense());
        for i in 0..9 {
            for j in 0..4 {
                let e: f64 = (0..6).map(|k| da[i * 6 + k] * db[k * 4 + j]).sum();
                assert!((e - dab[i * 4 + j]).abs() < 1e-14);
            }
        }
    }
}
