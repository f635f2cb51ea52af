//! The optimizers on problems written directly in Rust: Hock–Schittkowski 71 and 35, an
//! equality-constrained quadratic, an infeasible problem, and a model that fails in part
//! of its domain.

use eel_runtime::optim::{Nlp, Options, Point, Status, slsqp, sqp};

struct Problem {
    n: usize,
    lb: Vec<f64>,
    ub: Vec<f64>,
    cl: Vec<f64>,
    cu: Vec<f64>,
    f: fn(&[f64]) -> Option<Point>,
}

impl Nlp for Problem {
    fn n(&self) -> usize {
        self.n
    }
    fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        (self.lb.clone(), self.ub.clone())
    }
    fn constraint_bounds(&self) -> (Vec<f64>, Vec<f64>) {
        (self.cl.clone(), self.cu.clone())
    }
    fn evaluate(&mut self, x: &[f64]) -> Result<Point, String> {
        (self.f)(x).ok_or_else(|| "outside the model's domain".to_string())
    }
}

fn hs071() -> Problem {
    Problem {
        n: 4,
        lb: vec![1.0; 4],
        ub: vec![5.0; 4],
        cl: vec![25.0, 40.0],
        cu: vec![f64::INFINITY, 40.0],
        f: |x| {
            let (a, b, c, d) = (x[0], x[1], x[2], x[3]);
            Some(Point {
                f: a * d * (a + b + c) + c,
                grad: vec![d * (2.0 * a + b + c), a * d, a * d + 1.0, a * (a + b + c)],
                c: vec![a * b * c * d, a * a + b * b + c * c + d * d],
                jac: vec![
                    b * c * d,
                    a * c * d,
                    a * b * d,
                    a * b * c,
                    2.0 * a,
                    2.0 * b,
                    2.0 * c,
                    2.0 * d,
                ],
            })
        },
    }
}

fn hs035() -> Problem {
    Problem {
        n: 3,
        lb: vec![0.0; 3],
        ub: vec![f64::INFINITY; 3],
        cl: vec![0.0],
        cu: vec![f64::INFINITY],
        f: |x| {
            let (a, b, c) = (x[0], x[1], x[2]);
            Some(Point {
                f: 9.0 - 8.0 * a - 6.0 * b - 4.0 * c
                    + 2.0 * a * a
                    + 2.0 * b * b
                    + c * c
                    + 2.0 * a * b
                    + 2.0 * a * c,
                grad: vec![
                    -8.0 + 4.0 * a + 2.0 * b + 2.0 * c,
                    -6.0 + 4.0 * b + 2.0 * a,
                    -4.0 + 2.0 * c + 2.0 * a,
                ],
                c: vec![3.0 - a - b - 2.0 * c],
                jac: vec![-1.0, -1.0, -2.0],
            })
        },
    }
}

fn check(p: &mut Problem, x0: &[f64], f_star: f64, x_star: Option<&[f64]>) -> (usize, usize) {
    let opts = Options::default();
    let mut counts = (0, 0);
    for (k, which) in ["sqp", "slsqp"].iter().enumerate() {
        let r = if k == 0 {
            sqp::minimize(p, x0, &opts, &mut |_| {})
        } else {
            slsqp::minimize(p, x0, &opts, &mut |_| {})
        };
        assert_eq!(r.status, Status::Converged, "{which}: {r:?}");
        assert!(
            (r.f - f_star).abs() <= 1e-6 * f_star.abs().max(1.0),
            "{which}: f = {} vs {f_star}",
            r.f
        );
        if let Some(xs) = x_star {
            for (a, b) in r.x.iter().zip(xs) {
                assert!(
                    (a - b).abs() <= 1e-5 * b.abs().max(1.0),
                    "{which}: x = {:?} vs {xs:?}",
                    r.x
                );
            }
        }
        if k == 0 {
            counts.0 = r.evaluations;
        } else {
            counts.1 = r.evaluations;
        }
    }
    counts
}

#[test]
fn hs071_by_both_optimizers() {
    let x_star = [1.0, 4.742_999_4, 3.821_150_3, 1.379_408_2];
    check(
        &mut hs071(),
        &[1.0, 5.0, 5.0, 1.0],
        17.014_017_3,
        Some(&x_star),
    );
}

#[test]
fn hs035_by_both_optimizers() {
    check(
        &mut hs035(),
        &[0.5, 0.5, 0.5],
        1.0 / 9.0,
        Some(&[4.0 / 3.0, 7.0 / 9.0, 4.0 / 9.0]),
    );
}

#[test]
fn an_infeasible_problem_is_reported() {
    // x >= 2 and x <= 1 (as constraints, so the QP is inconsistent).
    let mut p = Problem {
        n: 1,
        lb: vec![-10.0],
        ub: vec![10.0],
        cl: vec![2.0, f64::NEG_INFINITY],
        cu: vec![f64::INFINITY, 1.0],
        f: |x| {
            Some(Point {
                f: x[0] * x[0],
                grad: vec![2.0 * x[0]],
                c: vec![x[0], x[0]],
                jac: vec![1.0, 1.0],
            })
        },
    };
    let r = sqp::minimize(&mut p, &[0.0], &Options::default(), &mut |_| {});
    assert_eq!(r.status, Status::Infeasible, "{r:?}");
}

#[test]
fn the_line_search_backs_off_where_the_model_fails() {
    // f = (x - 3)^2 + x^4/10 (minimum near x = 1.81) is defined only for x < 2 (the
    // model "fails" beyond). From x = -8 the first full step lands at the upper bound
    // x = 10, in the failing region, so the line search must back off.
    let mut p = Problem {
        n: 1,
        lb: vec![-10.0],
        ub: vec![10.0],
        cl: vec![],
        cu: vec![],
        f: |x| {
            if x[0] >= 2.0 {
                return None;
            }
            Some(Point {
                f: (x[0] - 3.0).powi(2) + 0.1 * x[0].powi(4),
                grad: vec![2.0 * (x[0] - 3.0) + 0.4 * x[0].powi(3)],
                c: vec![],
                jac: vec![],
            })
        },
    };
    let r = sqp::minimize(&mut p, &[-8.0], &Options::default(), &mut |_| {});
    assert_eq!(r.status, Status::Converged, "{r:?}");
    assert!(
        r.failed_evaluations > 0,
        "the test should exercise failed trial points: {r:?}"
    );
    assert!(r.x[0] < 2.0);
    let r = sqp::minimize(&mut p, &[1.95], &Options::default(), &mut |_| {});
    assert_eq!(r.status, Status::Converged, "{r:?}");
}

#[test]
fn a_failing_start_is_a_status() {
    let mut p = Problem {
        n: 1,
        lb: vec![-1.0],
        ub: vec![1.0],
        cl: vec![],
        cu: vec![],
        f: |_| None,
    };
    assert_eq!(
        sqp::minimize(&mut p, &[0.0], &Options::default(), &mut |_| {}).status,
        Status::EvaluationFailed
    );
    assert_eq!(
        slsqp::minimize(&mut p, &[0.0], &Options::default(), &mut |_| {}).status,
        Status::EvaluationFailed
    );
}

/// A deterministic noise of relative size 1e-8 in the objective, not in the gradient (as
/// a simulation's round-off noise): the value at `x` is a hash of its bits.
fn noise(x: &[f64]) -> f64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in x {
        h ^= v.to_bits();
        h = h.wrapping_mul(0x0100_0000_01b3);
        h ^= h >> 29;
    }
    ((h >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2e-8
}

/// SQP on a function whose values carry noise far above round-off (1e-8 of f, with the
/// exact gradient): near the optimum the predicted decreases fall below the noise, so
/// the line search cannot measure them. SQP measures the noise (Moré and Wild's
/// difference table) and takes the full steps the noise hides, so it converges to the
/// optimality tolerance in a bounded number of evaluations; without noise the same
/// problem converges too.
#[test]
fn sqp_converges_on_a_noisy_model_by_measuring_its_noise() {
    for noisy in [true, false] {
        let f: fn(&[f64]) -> Option<Point> = if noisy {
            |x| {
                let (a, b) = (x[0], x[1]);
                Some(Point {
                    f: 1.0 + 100.0 * (b - a * a).powi(2) + (1.0 - a).powi(2) + noise(x),
                    grad: vec![
                        -400.0 * a * (b - a * a) - 2.0 * (1.0 - a),
                        200.0 * (b - a * a),
                    ],
                    c: vec![],
                    jac: vec![],
                })
            }
        } else {
            |x| {
                let (a, b) = (x[0], x[1]);
                Some(Point {
                    f: 1.0 + 100.0 * (b - a * a).powi(2) + (1.0 - a).powi(2),
                    grad: vec![
                        -400.0 * a * (b - a * a) - 2.0 * (1.0 - a),
                        200.0 * (b - a * a),
                    ],
                    c: vec![],
                    jac: vec![],
                })
            }
        };
        let mut p = Problem {
            n: 2,
            lb: vec![-5.0; 2],
            ub: vec![5.0; 2],
            cl: vec![],
            cu: vec![],
            f,
        };
        let r = sqp::minimize(&mut p, &[-1.2, 1.0], &Options::default(), &mut |_| {});
        assert_eq!(r.status, Status::Converged, "noisy = {noisy}: {r:?}");
        assert!(
            (r.x[0] - 1.0).abs() < 1e-5 && (r.x[1] - 1.0).abs() < 1e-5,
            "noisy = {noisy}: {:?}",
            r.x
        );
        assert!(
            r.evaluations < 300,
            "noisy = {noisy}: {} evaluations",
            r.evaluations
        );
    }
}
