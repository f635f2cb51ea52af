//! Helpers for testing operators, shared by the runtime's, the standard library's and
//! users' operator tests (cargo feature `testing`): run one operator's forward pass on
//! concrete tensors ([`run_forward`]), and check its derivatives in both modes against
//! central finite differences with stated tolerances ([`check_op`]).
//!
//! ```
//! use eel_runtime::testing::{check_op, run_forward};
//! use eel_runtime::{CheckOptions, Registry, Tensor, Attrs};
//! let op = Registry::with_primitives().build("sin", &Attrs::new()).unwrap();
//! let y = run_forward(op.as_ref(), &[Tensor::vector(&[0.0, 1.0])]).unwrap();
//! assert!((y[0].data()[1] - 1f64.sin()).abs() < 1e-15);
//! let report = check_op(op, &[Tensor::vector(&[0.3, -0.2])], &CheckOptions::default(), 1e-7, 1e-12);
//! assert!(report.fd_error < 1e-7);
//! ```

use crate::check::{CheckOptions, CheckReport, check_operator};
use crate::error::OpError;
use crate::operator::Operator;
use crate::shape::Shape;
use crate::tensor::Tensor;
use std::sync::Arc;

/// Runs `op`'s forward pass on `inputs`: output shapes from [`Operator::output_shapes`],
/// outputs pre-filled with NaN (so an output the operator forgets to write shows), and no
/// saved state.
pub fn run_forward<O: Operator + ?Sized>(
    op: &O,
    inputs: &[Tensor],
) -> Result<Vec<Tensor>, OpError> {
    let shapes: Vec<&Shape> = inputs.iter().map(|t| t.shape()).collect();
    let mut out: Vec<Tensor> = op
        .output_shapes(&shapes)?
        .into_iter()
        .map(|s| Tensor::full(s, f64::NAN))
        .collect();
    let refs: Vec<&Tensor> = inputs.iter().collect();
    op.forward(&refs, &mut out, false)?;
    Ok(out)
}

/// Checks `op`'s derivatives at `inputs` with respect to every input: reverse mode
/// against central differences within `fd_tol`, and, where forward mode exists, forward
/// vs reverse and the dot-product test within `ad_tol`. Panics with the operator's name
/// and the report when a check fails (this is for tests); returns the report otherwise.
pub fn check_op(
    op: Arc<dyn Operator>,
    inputs: &[Tensor],
    opts: &CheckOptions,
    fd_tol: f64,
    ad_tol: f64,
) -> CheckReport {
    let name = op.name().to_string();
    let report = check_operator(op, inputs, opts)
        .unwrap_or_else(|e| panic!("{name}: the derivative check could not run: {e}"));
    report
        .verify(fd_tol, ad_tol)
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    report
}
