//! The Model layer binds parameters once and borrows them: after the first call, an
//! evaluation or a gradient of a model with 4 MB of parameters holds a few kB of extra
//! heap at most (the result vectors), not a copy of the parameters. Measured with a
//! peak-tracking global allocator in this test binary.

use peak_alloc::PeakAlloc;

/// Live heap bytes and their peak (the `peak_alloc` crate wraps the system allocator).
#[global_allocator]
static ALLOC: PeakAlloc = PeakAlloc;

/// The most heap a call held beyond what was live before it (a copy of the parameters
/// made during the call shows up here, even if it is freed before the call returns).
fn extra_peak(f: impl FnOnce()) -> usize {
    let before = ALLOC.current_usage();
    ALLOC.reset_peak_usage();
    f();
    ALLOC.peak_usage().saturating_sub(before)
}

#[test]
fn evaluations_do_not_copy_the_parameters() {
    let model = eel::compile_str(
        "mlp.eel",
        "param W1[500, 500] = 0.001\n\
         param W2[500, 500] = 0.002\n\
         design x[500] = 0.5 in [-10, 10]\n\
         minimize sum(tanh(matmul(W2, tanh(matmul(W1, x)))))\n",
    )
    .unwrap();
    let params: usize = model.params.iter().map(|p| p.value.numel() * 8).sum();
    assert_eq!(params, 4_000_000);
    let design = model.initial_design();
    let mut ev = model.program.evaluator();
    // The first calls size the evaluator's buffers.
    model.evaluate(&mut ev, &design).unwrap();
    model.gradients(&mut ev, &design, eel::Mode::Auto).unwrap();
    let eval = extra_peak(|| {
        model.evaluate(&mut ev, &design).unwrap();
    });
    let grad = extra_peak(|| {
        model.gradients(&mut ev, &design, eel::Mode::Auto).unwrap();
    });
    println!("extra peak heap: evaluation {eval} B, gradient {grad} B (parameters: {params} B)");
    // Results (an objective, a 500-element gradient) and bookkeeping: a few kB. A copy of
    // the parameters would be 4 MB.
    assert!(eval < 16_384, "an evaluation allocated {eval} B");
    assert!(grad < 65_536, "a gradient allocated {grad} B");
}
