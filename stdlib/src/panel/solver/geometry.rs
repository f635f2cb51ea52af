//! Panel geometry: quads and their frames, the body and wake panels, the trailing edge, the kernel's panel form.

use super::*;

pub(super) fn zero<T: Real>() -> T {
    T::cst(0.0)
}

/// Centroid, unit normal, area and tangent axes of a quad.
pub(super) fn quad<T: Real>(r: [V3<T>; 4]) -> PanelResult<QuadGeo<T>> {
    let d1 = sub(r[2], r[0]);
    let d2 = sub(r[3], r[1]);
    let av = scale(cross(d1, d2), T::cst(0.5));
    let area = norm(av);
    let scale_len = norm(d1).val().max(norm(d2).val());
    if area.val().is_nan() || area.val() <= 1e-14 * scale_len * scale_len {
        return Err(PhysicsError::invalid(format!(
            "degenerate panel (area {:e}) with vertices {:?}",
            area.val(),
            r.map(vals)
        )));
    }
    let n = scale(av, T::cst(1.0) / area);
    let c = scale(add(add(r[0], r[1]), add(r[2], r[3])), T::cst(0.25));
    let e = scale(sub(add(r[1], r[2]), add(r[0], r[3])), T::cst(0.5));
    let et = sub(e, scale(n, dot(e, n)));
    let le = norm(et);
    if le.val().is_nan() || le.val() <= 0.0 {
        return Err(PhysicsError::invalid("panel without an around direction"));
    }
    let l = scale(et, T::cst(1.0) / le);
    let m = cross(n, l);
    Ok((c, n, area, l, m))
}

pub(super) fn node<T: Real>(x: &[T], nj: usize, i: usize, j: usize) -> V3<T> {
    let k = (i * nj + j) * 3;
    [x[k], x[k + 1], x[k + 2]]
}

/// Panel geometry, kinematic velocity `V_kin = -(U x̂ + v)` and source strength
/// `σ = -n·V_kin` of every body panel (panel `(i, j)` is `i * (nj - 1) + j`).
pub(crate) fn body<T: Real>(
    ni: usize,
    nj: usize,
    x: &[T],
    v: &[T],
    u: T,
) -> PanelResult<Vec<Geo<T>>> {
    let mut out = Vec::with_capacity(ni * (nj - 1));
    for i in 0..ni {
        for j in 0..nj - 1 {
            let r = [
                node(x, nj, i, j),
                node(x, nj, i + 1, j),
                node(x, nj, i + 1, j + 1),
                node(x, nj, i, j + 1),
            ];
            let (c, n, area, l, m) =
                quad(r).map_err(|e| e.context(format!("body panel (i = {i}, j = {j})")))?;
            let vs = [
                node(v, nj, i, j),
                node(v, nj, i + 1, j),
                node(v, nj, i + 1, j + 1),
                node(v, nj, i, j + 1),
            ];
            let vm = scale(add(add(vs[0], vs[1]), add(vs[2], vs[3])), T::cst(0.25));
            let vkin = [-(u + vm[0]), -vm[1], -vm[2]];
            let sigma = -dot(n, vkin);
            out.push(Geo {
                r,
                c,
                n,
                area,
                l,
                m,
                vkin,
                sigma,
            });
        }
    }
    Ok(out)
}

/// Wake panels between consecutive lines (`[rows + 1][nj]`), row-major (row, strip).
pub(super) fn wake_panels<T: Real>(lines: &[Vec<V3<T>>]) -> PanelResult<Vec<Geo<T>>> {
    let mut out = Vec::new();
    for k in 0..lines.len().saturating_sub(1) {
        for j in 0..lines[k].len() - 1 {
            let r = [
                lines[k][j],
                lines[k + 1][j],
                lines[k + 1][j + 1],
                lines[k][j + 1],
            ];
            // A strip behind a trailing-edge segment of zero length (the robot's
            // collapsed cap rows) has panels of exactly zero area: they shed nothing
            // (kernel::Regime::Null) and stay degenerate as long as the segment does.
            let te = sub(lines[0][j + 1], lines[0][j]);
            if [te[0].val(), te[1].val(), te[2].val()] == [0.0; 3] {
                out.push(Geo {
                    r,
                    c: scale(add(add(r[0], r[1]), add(r[2], r[3])), T::cst(0.25)),
                    n: [zero(); 3],
                    area: zero(),
                    l: [zero(); 3],
                    m: [zero(); 3],
                    vkin: [zero(); 3],
                    sigma: zero(),
                });
                continue;
            }
            let (c, n, area, l, m) =
                quad(r).map_err(|e| e.context(format!("wake panel (row {k}, strip {j})")))?;
            out.push(Geo {
                r,
                c,
                n,
                area,
                l,
                m,
                vkin: [zero(); 3],
                sigma: zero(),
            });
        }
    }
    Ok(out)
}

/// Number of wake rows at step `n`.
pub(super) fn wake_rows(cfg: &Config, n: usize) -> usize {
    if cfg.steady_wake.is_some() {
        1
    } else if cfg.wake_rows > 0 {
        (n + 1).min(cfg.wake_rows)
    } else {
        n + 1
    }
}

/// Wake lines at step `n` from the trailing-edge lines `te(m)` of steps `m <= n`:
/// line 0 is `T(n)`; line `k >= 1` is `T(n - k + 1) - (k - 1 + f) U dt x̂`
/// (steady: one line `T(n) - L x̂`).
pub(super) fn wake_lines<T: Real>(
    cfg: &Config,
    n: usize,
    te: &dyn Fn(usize) -> Vec<V3<T>>,
    u: T,
    dt: T,
) -> Vec<Vec<V3<T>>> {
    let rows = wake_rows(cfg, n);
    let mut lines = vec![te(n)];
    for k in 1..=rows {
        let (base, shift) = match cfg.steady_wake {
            Some(len) => (te(n), T::cst(len)),
            None => (te(n + 1 - k), u * dt * (k as f64 - 1.0 + cfg.first_wake)),
        };
        lines.push(base.iter().map(|p| [p[0] - shift, p[1], p[2]]).collect());
    }
    lines
}

/// Trailing-edge line of a node array: `T_j = (X[0, j] + X[ni, j]) / 2`.
pub(super) fn te_line<T: Real>(ni: usize, nj: usize, x: &[T]) -> Vec<V3<T>> {
    (0..nj)
        .map(|j| scale(add(node(x, nj, 0, j), node(x, nj, ni, j)), T::cst(0.5)))
        .collect()
}

pub(super) fn to_kernel<T: Real>(g: &Geo<T>) -> Panel {
    let r = g.r.map(vals);
    let d1 = kernel_sub(r[2], r[0]);
    let d2 = kernel_sub(r[3], r[1]);
    Panel {
        r,
        c: vals(g.c),
        n: vals(g.n),
        area: g.area.val(),
        diam: norm(d1).max(norm(d2)),
    }
}

pub(super) fn kernel_sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
