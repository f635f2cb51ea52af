//! Dense f64 tensors with a static row-major shape.

use crate::error::OpError;
use crate::shape::Shape;
use std::fmt;

/// A dense, row-major array of `f64` with a fixed shape.
#[derive(Clone, PartialEq, Default)]
pub struct Tensor {
    shape: Shape,
    data: Vec<f64>,
}

impl Tensor {
    /// A tensor from a shape and its row-major data; errors if the lengths differ.
    pub fn new(shape: impl Into<Shape>, data: Vec<f64>) -> Result<Self, OpError> {
        let shape = shape.into();
        if shape.numel() != data.len() {
            return Err(OpError::invalid(
                "tensor",
                format!(
                    "shape {shape} holds {} elements but {} values were given",
                    shape.numel(),
                    data.len()
                ),
            ));
        }
        Ok(Tensor { shape, data })
    }

    /// A tensor from parts whose lengths are known to agree.
    pub(crate) fn from_parts(shape: Shape, data: Vec<f64>) -> Self {
        debug_assert_eq!(shape.numel(), data.len());
        Tensor { shape, data }
    }

    /// A rank-0 tensor.
    pub fn scalar(v: f64) -> Self {
        Tensor {
            shape: Shape::scalar(),
            data: vec![v],
        }
    }

    /// A rank-1 tensor holding `v`.
    pub fn vector(v: &[f64]) -> Self {
        Tensor {
            shape: Shape::new(&[v.len()]),
            data: v.to_vec(),
        }
    }

    /// A rank-2 tensor from rows; errors if the rows have different lengths.
    pub fn matrix(rows: &[&[f64]]) -> Result<Self, OpError> {
        let n = rows.first().map_or(0, |r| r.len());
        let mut data = Vec::with_capacity(rows.len() * n);
        for r in rows {
            if r.len() != n {
                return Err(OpError::invalid("tensor", "matrix rows differ in length"));
            }
            data.extend_from_slice(r);
        }
        Tensor::new([rows.len(), n], data)
    }

    /// A tensor of zeros.
    pub fn zeros(shape: impl Into<Shape>) -> Self {
        Tensor::full(shape, 0.0)
    }

    /// A tensor filled with `v`.
    pub fn full(shape: impl Into<Shape>, v: f64) -> Self {
        let shape = shape.into();
        let n = shape.numel();
        Tensor {
            shape,
            data: vec![v; n],
        }
    }

    /// A tensor whose element `i` (row-major) is `f(i)`.
    pub fn from_fn(shape: impl Into<Shape>, f: impl FnMut(usize) -> f64) -> Self {
        let shape = shape.into();
        let data = (0..shape.numel()).map(f).collect();
        Tensor { shape, data }
    }

    /// The shape.
    pub fn shape(&self) -> &Shape {
        &self.shape
    }

    /// The dimensions.
    pub fn dims(&self) -> &[usize] {
        self.shape.dims()
    }

    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.data.len()
    }

    /// Row-major data.
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// Mutable row-major data.
    pub fn data_mut(&mut self) -> &mut [f64] {
        &mut self.data
    }

    /// Consumes the tensor, returning its data.
    pub fn into_data(self) -> Vec<f64> {
        self.data
    }

    /// The single value of a one-element tensor.
    pub fn item(&self) -> Option<f64> {
        (self.data.len() == 1).then(|| self.data[0])
    }

    /// The same data under another shape with the same element count.
    pub fn reshaped(mut self, shape: impl Into<Shape>) -> Result<Self, OpError> {
        let shape = shape.into();
        if shape.numel() != self.data.len() {
            return Err(OpError::invalid(
                "reshape",
                format!("cannot view {} as {shape}", self.shape),
            ));
        }
        self.shape = shape;
        Ok(self)
    }

    /// Elementwise `self += other` (same shape).
    pub fn add_assign(&mut self, other: &Tensor) {
        debug_assert_eq!(self.shape, other.shape);
        for (a, b) in self.data.iter_mut().zip(&other.data) {
            *a += b;
        }
    }

    /// Elementwise `self *= s`.
    pub fn scale(&mut self, s: f64) {
        self.data.iter_mut().for_each(|a| *a *= s);
    }

    /// Sum of elementwise products with a tensor of the same element count.
    pub fn dot(&self, other: &Tensor) -> f64 {
        self.data.iter().zip(&other.data).map(|(a, b)| a * b).sum()
    }

    /// Largest absolute value (0 for an empty tensor).
    pub fn max_abs(&self) -> f64 {
        self.data.iter().fold(0.0, |m, v| m.max(v.abs()))
    }

    /// Whether every element is finite.
    pub fn is_finite(&self) -> bool {
        self.data.iter().all(|v| v.is_finite())
    }

    /// Resizes this buffer in place to `shape` (contents unspecified but initialized).
    pub(crate) fn reset(&mut self, shape: &Shape) {
        self.shape.set(shape.dims());
        self.data.resize(shape.numel(), 0.0);
    }

    /// Like `reset`, but reports an allocation failure instead of aborting.
    pub(crate) fn try_reset(&mut self, shape: &Shape) -> Result<(), OpError> {
        let n = shape.numel();
        if n > self.data.len() {
            self.data
                .try_reserve_exact(n - self.data.len())
                .map_err(|_| {
                    OpError::numerical(
                        "tensor",
                        format!("cannot allocate {n} elements for a tensor of shape {shape}"),
                    )
                })?;
        }
        self.reset(shape);
        Ok(())
    }

    /// A zero tensor, or an error if the memory cannot be allocated.
    pub fn try_zeros(shape: impl Into<Shape>) -> Result<Self, OpError> {
        let shape = shape.into();
        let mut t = Tensor::default();
        t.try_reset(&shape)?;
        t.data.fill(0.0);
        Ok(t)
    }
}

impl fmt::Debug for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Tensor{}", self.shape)?;
        if self.data.len() <= 16 {
            write!(f, "{:?}", self.data)
        } else {
            write!(f, "[{} values]", self.data.len())
        }
    }
}

impl From<f64> for Tensor {
    fn from(v: f64) -> Self {
        Tensor::scalar(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn construction_checks_length() {
        assert!(Tensor::new([2, 2], vec![1.0; 3]).is_err());
        let t = Tensor::matrix(&[&[1.0, 2.0], &[3.0, 4.0]]).unwrap();
        assert_eq!(t.dims(), &[2, 2]);
        assert!(Tensor::matrix(&[&[1.0, 2.0], &[3.0]]).is_err());
        assert_eq!(Tensor::scalar(2.5).item(), Some(2.5));
    }
}
