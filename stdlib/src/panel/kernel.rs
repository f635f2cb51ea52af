//! Influence of a constant-strength quadrilateral panel at a point, and its exact
//! reverse-mode derivative with respect to the point and the panel's data.
//!
//! With `Q` on the panel, `n` its unit normal (vertex order counter-clockwise about `n`),
//! `c` its centroid and `d = P - c`:
//!
//! - doublet: `Ω(P) = ∫ n·(P - Q) / |P - Q|³ dS`, the signed solid angle of the panel's
//!   edge loop (`+2π` just on the `n` side, `-2π` just behind). It is computed from the
//!   two triangles `(R1, R2, R3)` and `(R1, R3, R4)` with the Van Oosterom–Strackee
//!   formula `Ω_t = -2 atan2(a·(b×c), |a||b||c| + (a·b)|c| + (a·c)|b| + (b·c)|a|)`
//!   (`a, b, c` the vertices minus `P`); the diagonal cancels, so this is exact for the
//!   loop of four straight edges, planar or not. A unit doublet panel induces
//!   `φ = Ω / 4π`.
//! - source: `I(P) = ∫ dS / |P - Q| = Σ_k A1_k GL_k - h Ω` (Hess–Smith / VSAERO), with
//!   per edge `a_k = P - R_k`, `s_k = R_{k+1} - R_k`, `A1_k = n·(s_k × a_k)`,
//!   `GL_k = ln((A + B + S)/(A + B - S)) / S` (`A = |P - R_k|`, `B = |P - R_{k+1}|`,
//!   `S = |s_k|`) and `h = d·n`. A unit source panel induces `φ = -I / 4π`.
//!   Edges shorter than `1e-12` times the panel diameter (collapsed poles) contribute
//!   nothing (their term tends to zero); their derivative is the limit
//!   `∂(A1 GL)/∂s = 2 (a × n)/(A + B)`.
//! - far field (`|d| > far · diameter`, `far > 0`): point doublet `Ω = area n·d / |d|³`
//!   and point source `I = area / |d|`.
//! - self influence (the collocation point is the panel's own centroid, approached from
//!   inside the body): `Ω = -2π` exactly, `I` by the formula above with `h = 0`.
//!
//! The reverse pass [`influence_rev`] accumulates `w_Ω ∂Ω/∂(P, R_k, n, c, area) +
//! w_I ∂I/∂(...)` by hand: `dΩ_t = -2 (D dN - N dD)/(N² + D²)` with
//! `∂N/∂a = b×c` (cyclic) and `∂D/∂a = â(|b||c| + b·c) + b|c| + c|b|`;
//! `∂GL/∂u = -2/(u² - S²)`, `∂GL/∂S = (2u/(u² - S²) - GL)/S` with `u = A + B`;
//! `d A1 = dn·(s×a) + ds·(a×n) + da·(n×s)`.

use std::f64::consts::PI;

/// The data of one panel the kernel reads (derived from its four vertices).
#[derive(Clone, Copy, Debug, Default)]
pub struct Panel {
    /// Vertices, counter-clockwise about `n`.
    pub r: [[f64; 3]; 4],
    /// Centroid (vertex average), also the collocation point.
    pub c: [f64; 3],
    /// Unit normal (direction of the vector area).
    pub n: [f64; 3],
    /// Area (length of the vector area).
    pub area: f64,
    /// Diameter (longer diagonal), for the far-field test.
    pub diam: f64,
}

/// Cotangents of a panel's data.
#[derive(Clone, Copy, Debug, Default)]
pub struct PanelBar {
    /// Of the vertices.
    pub r: [[f64; 3]; 4],
    /// Of the centroid.
    pub c: [f64; 3],
    /// Of the unit normal.
    pub n: [f64; 3],
    /// Of the area.
    pub area: f64,
}

impl PanelBar {
    /// Adds `o` into `self`.
    pub fn add(&mut self, o: &PanelBar) {
        for k in 0..4 {
            for d in 0..3 {
                self.r[k][d] += o.r[k][d];
            }
        }
        for d in 0..3 {
            self.c[d] += o.c[d];
            self.n[d] += o.n[d];
        }
        self.area += o.area;
    }
}

#[inline]
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
#[inline]
fn axpy(y: &mut [f64; 3], s: f64, x: [f64; 3]) {
    y[0] += s * x[0];
    y[1] += s * x[1];
    y[2] += s * x[2];
}

/// How a panel is seen from a point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Regime {
    /// The exact formulas.
    Near,
    /// Point doublet / point source.
    Far,
    /// The panel's own collocation point.
    SelfPanel,
    /// A panel of zero area (a wake panel behind a trailing-edge segment of zero length):
    /// no influence.
    Null,
}

/// The regime of `pan` seen from `p` (`far <= 0` disables the far field).
#[inline]
pub fn regime(p: [f64; 3], pan: &Panel, far: f64, is_self: bool) -> Regime {
    if pan.area == 0.0 {
        Regime::Null
    } else if is_self {
        Regime::SelfPanel
    } else if far > 0.0 && norm(sub(p, pan.c)) > far * pan.diam {
        Regime::Far
    } else {
        Regime::Near
    }
}

/// `(Ω, I)` of `pan` at `p`; `I` is computed only if `want_source` (else 0).
#[inline]
pub fn influence(p: [f64; 3], pan: &Panel, reg: Regime, want_source: bool) -> (f64, f64) {
    if reg == Regime::Null {
        return (0.0, 0.0);
    }
    let d = sub(p, pan.c);
    if reg == Regime::Far {
        let r2 = dot(d, d);
        let r = r2.sqrt();
        let om = pan.area * dot(pan.n, d) / (r2 * r);
        return (om, if want_source { pan.area / r } else { 0.0 });
    }
    let v: [[f64; 3]; 4] = [
        sub(pan.r[0], p),
        sub(pan.r[1], p),
        sub(pan.r[2], p),
        sub(pan.r[3], p),
    ];
    let len = [norm(v[0]), norm(v[1]), norm(v[2]), norm(v[3])];
    let om = if reg == Regime::SelfPanel {
        -2.0 * PI
    } else {
        let tri = |i: usize, j: usize, k: usize| {
            let (a, b, c) = (v[i], v[j], v[k]);
            let (la, lb, lc) = (len[i], len[j], len[k]);
            let num = dot(a, cross(b, c));
            let den = la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la;
            -2.0 * num.atan2(den)
        };
        tri(0, 1, 2) + tri(0, 2, 3)
    };
    if !want_source {
        return (om, 0.0);
    }
    let h = if reg == Regime::SelfPanel {
        0.0
    } else {
        dot(d, pan.n)
    };
    let mut src = -h * om;
    let tiny = 1e-12 * pan.diam;
    for k in 0..4 {
        let k1 = (k + 1) % 4;
        let s = sub(pan.r[k1], pan.r[k]);
        let sl = norm(s);
        if sl <= tiny {
            continue;
        }
        let u = len[k] + len[k1];
        let den = u - sl;
        if den <= 1e-13 * u {
            continue;
        }
        let gl = ((u + sl) / den).ln() / sl;
        // a_k = P - R_k = -v[k]
        let a1 = -dot(pan.n, cross(s, v[k]));
        src += a1 * gl;
    }
    (om, src)
}

/// Reverse pass of [`influence`]: adds `w_om ∂Ω + w_src ∂I` with respect to the point
/// into `pbar` and with respect to the panel data into `bar`. Returns `(Ω, I)`.
#[inline]
pub fn influence_rev(
    p: [f64; 3],
    pan: &Panel,
    reg: Regime,
    want_source: bool,
    w_om: f64,
    w_src: f64,
    pbar: &mut [f64; 3],
    bar: &mut PanelBar,
) -> (f64, f64) {
    if reg == Regime::Null {
        return (0.0, 0.0);
    }
    let d = sub(p, pan.c);
    let w_src = if want_source { w_src } else { 0.0 };
    if reg == Regime::Far {
        let r2 = dot(d, d);
        let r = r2.sqrt();
        let r3 = r2 * r;
        let nd = dot(pan.n, d);
        let om = pan.area * nd / r3;
        let src = pan.area / r;
        // Ω = area n·d / r³
        bar.area += w_om * nd / r3 + w_src / r;
        axpy(&mut bar.n, w_om * pan.area / r3, d);
        let mut dbar = [0.0; 3];
        axpy(&mut dbar, w_om * pan.area / r3, pan.n);
        axpy(&mut dbar, -3.0 * w_om * om / r2, d);
        axpy(&mut dbar, -w_src * src / r2, d);
        axpy(pbar, 1.0, dbar);
        axpy(&mut bar.c, -1.0, dbar);
        return (om, if want_source { src } else { 0.0 });
    }
    let v: [[f64; 3]; 4] = [
        sub(pan.r[0], p),
        sub(pan.r[1], p),
        sub(pan.r[2], p),
        sub(pan.r[3], p),
    ];
    let len = [norm(v[0]), norm(v[1]), norm(v[2]), norm(v[3])];
    // Cotangents of v[k] = R_k - P and of len[k] = |v[k]|.
    let mut vbar = [[0.0f64; 3]; 4];
    let mut lbar = [0.0f64; 4];
    let h = if reg == Regime::SelfPanel {
        0.0
    } else {
        dot(d, pan.n)
    };
    let mut om = -2.0 * PI;
    if reg != Regime::SelfPanel {
        om = 0.0;
        let om_bar = w_om - w_src * h;
        for (i, j, k) in [(0usize, 1usize, 2usize), (0, 2, 3)] {
            let (a, b, c) = (v[i], v[j], v[k]);
            let (la, lb, lc) = (len[i], len[j], len[k]);
            let (ab, ac, bc) = (dot(a, b), dot(a, c), dot(b, c));
            let num = dot(a, cross(b, c));
            let den = la * lb * lc + ab * lc + ac * lb + bc * la;
            om += -2.0 * num.atan2(den);
            let g = om_bar * -2.0 / (num * num + den * den);
            let nb = g * den;
            let db = -g * num;
            axpy(&mut vbar[i], nb, cross(b, c));
            axpy(&mut vbar[j], nb, cross(c, a));
            axpy(&mut vbar[k], nb, cross(a, b));
            // D = la lb lc + ab lc + ac lb + bc la
            axpy(&mut vbar[i], db * lc, b);
            axpy(&mut vbar[i], db * lb, c);
            axpy(&mut vbar[j], db * lc, a);
            axpy(&mut vbar[j], db * la, c);
            axpy(&mut vbar[k], db * lb, a);
            axpy(&mut vbar[k], db * la, b);
            lbar[i] += db * (lb * lc + bc);
            lbar[j] += db * (la * lc + ac);
            lbar[k] += db * (la * lb + ab);
        }
    }
    let mut src = 0.0;
    if want_source {
        src = -h * om;
        if reg != Regime::SelfPanel {
            // h = d·n
            let hbar = -w_src * om;
            axpy(pbar, hbar, pan.n);
            axpy(&mut bar.c, -hbar, pan.n);
            axpy(&mut bar.n, hbar, d);
        }
        let tiny = 1e-12 * pan.diam;
        for k in 0..4 {
            let k1 = (k + 1) % 4;
            let s = sub(pan.r[k1], pan.r[k]);
            let sl = norm(s);
            if sl <= tiny {
                // Collapsed edge: the term is 0, but its gradient in s is the limit
                // GL (a × n) with GL -> 2 / (A + B) (the term is ~ s·(a × n) GL).
                let u = len[k] + len[k1];
                if u > 0.0 {
                    let a = [-v[k][0], -v[k][1], -v[k][2]];
                    let mut sbar = cross(a, pan.n);
                    for e in &mut sbar {
                        *e *= w_src * 2.0 / u;
                    }
                    axpy(&mut bar.r[k1], 1.0, sbar);
                    axpy(&mut bar.r[k], -1.0, sbar);
                }
                continue;
            }
            let u = len[k] + len[k1];
            let den = u - sl;
            if den <= 1e-13 * u {
                continue;
            }
            let gl = ((u + sl) / den).ln() / sl;
            let a = [-v[k][0], -v[k][1], -v[k][2]];
            let sxa = cross(s, a);
            let a1 = dot(pan.n, sxa);
            src += a1 * gl;
            let a1bar = w_src * gl;
            let glbar = w_src * a1;
            let q = u * u - sl * sl;
            let ubar = glbar * (-2.0 / q);
            let slbar = glbar * (2.0 * u / q - gl) / sl;
            lbar[k] += ubar;
            lbar[k1] += ubar;
            // A1 = n·(s × a)
            axpy(&mut bar.n, a1bar, sxa);
            let mut sbar = cross(a, pan.n);
            for e in &mut sbar {
                *e *= a1bar;
            }
            axpy(&mut sbar, slbar / sl, s);
            // a = -v[k]
            axpy(&mut vbar[k], -a1bar, cross(pan.n, s));
            // s = R_{k1} - R_k
            axpy(&mut bar.r[k1], 1.0, sbar);
            axpy(&mut bar.r[k], -1.0, sbar);
        }
    }
    for k in 0..4 {
        if lbar[k] != 0.0 {
            let l = len[k];
            let vk = v[k];
            axpy(&mut vbar[k], lbar[k] / l, vk);
        }
        axpy(&mut bar.r[k], 1.0, vbar[k]);
        axpy(pbar, -1.0, vbar[k]);
    }
    (om, src)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panel(r: [[f64; 3]; 4]) -> Panel {
        let d1 = sub(r[2], r[0]);
        let d2 = sub(r[3], r[1]);
        let av = cross(d1, d2);
        let a2 = norm(av);
        let n = [av[0] / a2, av[1] / a2, av[2] / a2];
        let mut c = [0.0; 3];
        for v in &r {
            for k in 0..3 {
                c[k] += 0.25 * v[k];
            }
        }
        Panel {
            r,
            c,
            n,
            area: 0.5 * a2,
            diam: norm(d1).max(norm(d2)),
        }
    }

    fn skewed() -> Panel {
        panel([
            [0.0, 0.0, 0.0],
            [1.1, 0.1, 0.05],
            [1.0, 0.9, -0.04],
            [-0.1, 1.0, 0.02],
        ])
    }

    /// Brute-force quadrature of Ω and I over the bilinear... here over the two flat
    /// triangles of a planar panel (midpoint rule on a fine subdivision).
    fn quadrature(p: [f64; 3], pan: &Panel) -> (f64, f64) {
        let m = 400;
        let (mut om, mut src) = (0.0, 0.0);
        for (i, j, k) in [(0, 1, 2), (0, 2, 3)] {
            let (a, b, c) = (pan.r[i], pan.r[j], pan.r[k]);
            let e1 = sub(b, a);
            let e2 = sub(c, a);
            let nv = cross(e1, e2);
            let area = 0.5 * norm(nv) / (m * m) as f64;
            let nn = [nv[0] / norm(nv), nv[1] / norm(nv), nv[2] / norm(nv)];
            for u in 0..m {
                for w in 0..m - u {
                    for (du, dw, ok) in [
                        (1.0 / 3.0, 1.0 / 3.0, true),
                        (2.0 / 3.0, 2.0 / 3.0, w + u + 1 < m),
                    ] {
                        if !ok {
                            continue;
                        }
                        let (s, t) = ((u as f64 + du) / m as f64, (w as f64 + dw) / m as f64);
                        let q = [
                            a[0] + s * e1[0] + t * e2[0],
                            a[1] + s * e1[1] + t * e2[1],
                            a[2] + s * e1[2] + t * e2[2],
                        ];
                        let dpq = sub(p, q);
                        let r = norm(dpq);
                        om += area * dot(nn, dpq) / (r * r * r);
                        src += area / r;
                    }
                }
            }
        }
        (om, src)
    }

    #[test]
    fn flat_panel_matches_quadrature_above_and_below() {
        let pan = panel([
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.2, 0.8, 0.0],
            [0.1, 1.0, 0.0],
        ]);
        for p in [
            [0.3, 0.4, 0.7],
            [0.5, 0.2, -0.3],
            [2.0, -1.0, 0.5],
            [0.6, 0.5, 0.05],
        ] {
            let (om, src) = influence(p, &pan, Regime::Near, true);
            let (oq, sq) = quadrature(p, &pan);
            assert!(
                (om - oq).abs() < 2e-3 * oq.abs().max(0.1),
                "{p:?}: {om} vs {oq}"
            );
            assert!((src - sq).abs() < 2e-3 * sq, "{p:?}: {src} vs {sq}");
        }
        // Just above / below the centre: ±2π.
        let (om, _) = influence([0.55, 0.45, 1e-9], &pan, Regime::Near, false);
        assert!((om - 2.0 * PI).abs() < 1e-6, "{om}");
        let (om, _) = influence([0.55, 0.45, -1e-9], &pan, Regime::Near, false);
        assert!((om + 2.0 * PI).abs() < 1e-6, "{om}");
        // The far field approaches the exact formulas.
        let p = [8.0, 5.0, 6.0];
        let (o1, s1) = influence(p, &pan, Regime::Near, true);
        let (o2, s2) = influence(p, &pan, Regime::Far, true);
        assert!((o1 - o2).abs() < 1e-3 * o1.abs() && (s1 - s2).abs() < 1e-3 * s1);
    }

    #[test]
    fn reverse_pass_matches_central_differences() {
        for pan in [skewed(), collapsed()] {
            reverse_check(pan);
        }
    }

    /// A triangle: vertices 0 and 1 coincide (a collapsed pole).
    fn collapsed() -> Panel {
        panel([
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [1.0, 0.9, -0.04],
            [-0.1, 1.0, 0.02],
        ])
    }

    fn reverse_check(pan: Panel) {
        let points = [
            ([0.4, 0.6, 0.5], Regime::Near),
            ([1.5, -0.3, -0.4], Regime::Near),
            ([6.0, 4.0, 3.0], Regime::Far),
            (pan.c, Regime::SelfPanel),
        ];
        let (wo, ws) = (0.7, -1.3);
        let f = |p: [f64; 3], pan: &Panel, reg: Regime| {
            let (o, s) = influence(p, pan, reg, true);
            if reg == Regime::SelfPanel {
                ws * s
            } else {
                wo * o + ws * s
            }
        };
        for (p, reg) in points {
            let mut pbar = [0.0; 3];
            let mut bar = PanelBar::default();
            influence_rev(p, &pan, reg, true, wo, ws, &mut pbar, &mut bar);
            let h = 1e-6;
            let mut worst: f64 = 0.0;
            let mut check = |exact: f64, fd: f64| {
                worst = worst.max((exact - fd).abs() / fd.abs().max(1e-3));
            };
            for k in 0..3 {
                if reg == Regime::SelfPanel {
                    break; // the point is the centroid there
                }
                let (mut pp, mut pm) = (p, p);
                pp[k] += h;
                pm[k] -= h;
                check(pbar[k], (f(pp, &pan, reg) - f(pm, &pan, reg)) / (2.0 * h));
            }
            for v in 0..4 {
                for k in 0..3 {
                    let (mut a, mut b) = (pan, pan);
                    a.r[v][k] += h;
                    b.r[v][k] -= h;
                    check(bar.r[v][k], (f(p, &a, reg) - f(p, &b, reg)) / (2.0 * h));
                }
            }
            for k in 0..3 {
                let (mut a, mut b) = (pan, pan);
                a.n[k] += h;
                b.n[k] -= h;
                check(bar.n[k], (f(p, &a, reg) - f(p, &b, reg)) / (2.0 * h));
                if reg != Regime::SelfPanel {
                    let (mut a, mut b) = (pan, pan);
                    a.c[k] += h;
                    b.c[k] -= h;
                    check(bar.c[k], (f(p, &a, reg) - f(p, &b, reg)) / (2.0 * h));
                }
            }
            let (mut a, mut b) = (pan, pan);
            a.area += h;
            b.area -= h;
            check(bar.area, (f(p, &a, reg) - f(p, &b, reg)) / (2.0 * h));
            assert!(worst < 1e-6, "{reg:?} at {p:?}: relative error {worst:e}");
        }
    }
}
