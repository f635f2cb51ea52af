//! # Geometry
//!
//! The geometry-centric approach of PHYSICS.md §1: one B-spline volume is the truth, every
//! discipline's mesh is a fixed set of parametric coordinates in it, and design variables
//! move the volume through free-form deformation. Everything downstream of the design
//! variables is linear in control points except the small parameterization solve, so the
//! derivatives are exact sparse maps.
//!
//! | module | what it holds |
//! |---|---|
//! | [`bspline`] | bases (Cox–de Boor, clamped knots, any degree), curves, surfaces, volumes, JSON |
//! | [`sparse`] | the sparse evaluation maps `P = B C` and their transposes |
//! | [`linear`] | operators that are such maps, and constants |
//! | [`project`] | Newton projection of points to parametric coordinates (`geometry.project`) |
//! | [`fit`] | least-squares fitting of control points (`geometry.fit`) |
//! | [`ffd`] | free-form deformation blocks (`geometry.ffd_block`, `geometry.ffd`) |
//! | [`sectional`] | the sectional parameterization with its height/length solve (`geometry.sectional_ffd`) |
//! | [`mesh`] | panel mesh, beam nodes and cross-section wire-frames (`geometry.panel_mesh`, ...) |
//! | [`embed`] | point clouds (FEM meshes) embedded once in the volume and moved with it (`geometry.embed`) |
//! | [`motion`] | the static method's dynamic geometry from one module's displacement field (`geometry.module_motion`) |
//! | [`export`] | VTK (legacy ASCII) and SVG writers |
//!
//! Operators take the volume as the attribute `volume`, the path of a JSON file (relative
//! to the `.eel` file that names it), read once per process and cached. Layouts of every
//! output are in `docs/stdlib-geometry.md`.

pub mod bspline;
pub mod embed;
pub mod error;
pub mod export;
pub mod ffd;
pub mod fit;
pub mod linear;
pub mod mesh;
pub mod motion;
pub mod project;
pub mod sectional;
pub mod sparse;

pub use bspline::{BSpline, Basis};
pub use error::GeometryError;
pub use sparse::{BasisMatrix, LinearKernel};

use eel_runtime::{
    Arity, Attr, AttrKind, AttrSpec, Attrs, OpError, OpInfo, Operator, Registry, Shape, Tensor,
};
use linear::{Constant, LinearMap};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::SystemTime;

/// Volumes read so far, by canonical path, with the modification time and length of
/// the file they were read from (a changed file is read again).
type VolumeCache = HashMap<PathBuf, (Option<SystemTime>, u64, Arc<BSpline>)>;

fn cache() -> &'static Mutex<VolumeCache> {
    static CACHE: OnceLock<Mutex<VolumeCache>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// Reads the B-spline volume (three parametric directions, three coordinates) in the
/// JSON file `path`, once per process while the file is unchanged.
pub fn load_volume(path: &Path) -> Result<Arc<BSpline>, GeometryError> {
    let meta = std::fs::metadata(path)
        .map_err(|e| GeometryError::Io(format!("cannot read `{}`: {e}", path.display())))?;
    let key = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    let stamp = (meta.modified().ok(), meta.len());
    if let Some((t, n, v)) = cache().lock().map_err(poisoned)?.get(&key)
        && (*t, *n) == stamp
    {
        return Ok(v.clone());
    }
    let v = BSpline::read(path)?;
    if v.param_dims() != 3 || v.dim() != 3 {
        return Err(GeometryError::invalid(format!(
            "`{}` holds a B-spline with {} parametric direction(s) and {} coordinate(s); a volume in 3D is needed",
            path.display(),
            v.param_dims(),
            v.dim()
        )));
    }
    check_volume(path, &v)?;
    let v = Arc::new(v);
    cache()
        .lock()
        .map_err(poisoned)?
        .insert(key, (stamp.0, stamp.1, v.clone()));
    Ok(v)
}

/// A volume's control points are finite and span a solid: a volume collapsed to a
/// surface, a line or a point (no extent along a coordinate) is refused naming its file.
fn check_volume(path: &Path, v: &BSpline) -> Result<(), GeometryError> {
    let cp = v.control_points();
    if let Some(i) = cp.iter().position(|x| !x.is_finite()) {
        return Err(GeometryError::invalid(format!(
            "`{}`: control point {} has a non-finite coordinate",
            path.display(),
            i / 3
        )));
    }
    let mut extent = [0.0f64; 3];
    for (k, e) in extent.iter_mut().enumerate() {
        let (lo, hi) = cp
            .iter()
            .skip(k)
            .step_by(3)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        *e = hi - lo;
    }
    let size = extent.iter().fold(0.0f64, |m, &e| m.max(e));
    if let Some(k) = extent
        .iter()
        .position(|&e| e.is_nan() || e <= 1e-12 * size || e == 0.0)
    {
        return Err(GeometryError::invalid(format!(
            "`{}`: the B-spline volume is collapsed: its control points span {:e} along {} (extents {:?})",
            path.display(),
            extent[k],
            ["x", "y", "z"][k],
            extent
        )));
    }
    Ok(())
}

fn poisoned<T>(_: T) -> GeometryError {
    GeometryError::Io("the volume cache is poisoned".into())
}

/// The volume named by the `volume` attribute of operator `op`.
pub(crate) fn volume_attr(op: &str, a: &Attrs) -> Result<Arc<BSpline>, OpError> {
    let p = a.str(op, "volume")?;
    load_volume(Path::new(p)).map_err(|e| e.at(op))
}

/// The shape `[n_u, n_v, n_w, 3]` of a volume's control points.
pub(crate) fn cp_shape(v: &BSpline) -> Shape {
    let mut d = v.counts();
    d.push(v.dim());
    Shape::from(d)
}

/// The control points of a volume as a tensor of shape `[n_u, n_v, n_w, 3]`.
pub fn control_points(v: &BSpline) -> Tensor {
    Tensor::new(cp_shape(v), v.control_points().to_vec()).expect("the shape matches")
}

/// Parametric coordinates from a `Floats` attribute: whole triples, finite, inside the
/// volume's domain (a round-off excess of 1e-12 is clamped).
pub(crate) fn param_triples(
    op: &str,
    name: &str,
    v: &BSpline,
    a: &Attrs,
) -> Result<Vec<f64>, OpError> {
    let mut t = a.floats(op, name)?;
    if t.is_empty() || t.len() % 3 != 0 {
        return Err(OpError::invalid(
            op,
            format!(
                "`{name}` must list (u, v, w) triples, got {} number(s)",
                t.len()
            ),
        ));
    }
    let dom = v.domain();
    for (i, x) in t.iter_mut().enumerate() {
        let (lo, hi) = dom[i % 3];
        let tol = 1e-12 * (hi - lo);
        if !x.is_finite() || *x < lo - tol || *x > hi + tol {
            return Err(OpError::invalid(
                op,
                format!(
                    "`{name}`: point {} has parametric coordinate {} = {x}, outside [{lo}, {hi}]",
                    i / 3,
                    ["u", "v", "w"][i % 3]
                ),
            ));
        }
        *x = x.clamp(lo, hi);
    }
    Ok(t)
}

/// A non-negative integer attribute.
pub(crate) fn count_attr(op: &str, a: &Attrs, name: &str, min: usize) -> Result<usize, OpError> {
    let n = a.int(op, name)?;
    match usize::try_from(n) {
        Ok(n) if n >= min && n <= 100_000 => Ok(n),
        _ => Err(OpError::invalid(
            op,
            format!("`{name}` must be an integer from {min} to 100000, got {n}"),
        )),
    }
}

/// Checks that a mesh of `dims` nodes is not larger than [`bspline::MAX_COUNT`].
pub(crate) fn mesh_size(op: &str, dims: &[usize]) -> Result<(), OpError> {
    let n = dims
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .unwrap_or(usize::MAX);
    if n > bspline::MAX_COUNT {
        return Err(OpError::invalid(
            op,
            format!(
                "a mesh of {dims:?} nodes is larger than the supported {}",
                bspline::MAX_COUNT
            ),
        ));
    }
    Ok(())
}

/// The evaluation operator of `v` at `params` as `name`, output `[n, 3]` (or `output`).
pub(crate) fn evaluation_op(
    name: &str,
    v: &BSpline,
    params: &[f64],
    orders: &[usize],
    output: Option<Shape>,
) -> Result<Arc<dyn Operator>, OpError> {
    let map = v.basis_matrix(params, orders).map_err(|e| e.at(name))?;
    let n = LinearKernel::rows(&map);
    let out = output.unwrap_or_else(|| Shape::new(&[n, 3]));
    Ok(Arc::new(LinearMap::new(name, Arc::new(map), 3, cp_shape(v), out)?) as Arc<dyn Operator>)
}

/// The `volume` attribute (a path to a volume JSON file, required).
pub(crate) fn volume_spec() -> AttrSpec {
    AttrSpec::required("volume", AttrKind::Path)
}

/// Registers the `geometry.*` operators.
pub fn register(r: &mut Registry) {
    let mut add = |info: OpInfo| r.register(info).expect("geometry names are unique");
    add(OpInfo::new(
        "geometry.volume",
        "the control points [n_u, n_v, n_w, 3] of the B-spline volume in a JSON file",
        Arity::Fixed(vec![]),
        vec![volume_spec()],
        |a| {
            let v = volume_attr("geometry.volume", a)?;
            Ok(Arc::new(Constant::new("geometry.volume", control_points(&v))) as Arc<dyn Operator>)
        },
    ));
    add(OpInfo::new(
        "geometry.evaluate",
        "points [n, 3] (or parametric derivatives) of a volume at fixed (u, v, w), a sparse linear map of the control points",
        Arity::Fixed(vec!["control_points"]),
        vec![
            volume_spec(),
            AttrSpec::required("points", AttrKind::Floats),
            AttrSpec::optional("derivative", AttrKind::Ints, Attr::Ints(vec![0, 0, 0])),
        ],
        |a| {
            let op = "geometry.evaluate";
            let v = volume_attr(op, a)?;
            let t = param_triples(op, "points", &v, a)?;
            let d = a.ints(op, "derivative")?;
            if d.len() != 3 || d.iter().any(|&k| !(0..=8).contains(&k)) {
                return Err(OpError::invalid(
                    op,
                    format!("`derivative` must be three orders (du, dv, dw) in 0..=8, got {d:?}"),
                ));
            }
            let orders: Vec<usize> = d.iter().map(|&k| k as usize).collect();
            evaluation_op(op, &v, &t, &orders, None)
        },
    ));
    project::register(r);
    fit::register(r);
    ffd::register(r);
    sectional::register(r);
    mesh::register(r);
    motion::register(r);
    embed::register(r);
    declare_units(r);
}

/// The baseline volume of the eel robot shipped with the repository (for tests).
/// The geometry operators' units: control points, meshes and fitted fields keep the unit
/// of what they map (metres for geometry, m/s for a fitted velocity field), parametric
/// coordinates and stretches are dimensionless. A plain number is read as SI.
fn declare_units(r: &mut Registry) {
    use eel_runtime::{Dim, InUnit as I, OutUnit as O, UnitSig, Units};
    let m = Dim::METRE;
    let sig = |i: &[I], o: &[O]| Units::Sig(UnitSig::new(i, o));
    let like0 = || sig(&[I::Any], &[O::Like(0)]);
    // A mesh in metres, or parametric (dimensionless) with `parametric = true`.
    let mesh = || {
        Units::Custom(Arc::new(|d: &[Dim], a: &Attrs| {
            let parametric = matches!(a.get("parametric"), Some(Attr::Bool(true)));
            Ok(vec![if parametric {
                Dim::NONE
            } else {
                d.first().copied().unwrap_or(Dim::METRE)
            }])
        }))
    };
    for (name, units) in [
        ("geometry.volume", sig(&[], &[O::Is(m)])),
        ("geometry.evaluate", like0()),
        ("geometry.ffd_block", sig(&[], &[O::Is(m)])),
        ("geometry.ffd", like0()),
        ("geometry.fit", like0()),
        ("geometry.embed", like0()),
        ("geometry.ffd_points", like0()),
        (
            "geometry.project",
            sig(&[I::Is(m), I::Is(m)], &[O::Is(Dim::NONE)]),
        ),
        ("geometry.beam_nodes", like0()),
        ("geometry.sections", like0()),
        ("geometry.panel_mesh", mesh()),
        (
            "geometry.sectional_ffd",
            sig(
                &[I::Is(Dim::NONE), I::Is(m), I::Is(m)],
                &[O::Is(m), O::Is(m), O::Is(Dim::NONE), O::Is(m)],
            ),
        ),
        (
            "geometry.module_motion",
            // `rate` is d/dψ of the displacement (m per radian of phase; velocities are
            // 2π f rate).
            sig(&[I::Any], &[O::Like(0), O::Like(0)]),
        ),
    ] {
        r.declare_units(name, units)
            .expect("geometry operators are registered");
    }
}

#[cfg(test)]
pub(crate) fn baseline_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/eel/data/baseline_volume.json")
}

#[cfg(test)]
mod tests {
    use super::*;
    use eel_runtime::{CheckOptions, Graph, check_operator};

    pub(crate) fn registry() -> Registry {
        crate::registry()
    }

    fn attrs_with_volume() -> Attrs {
        Attrs::new().with("volume", Attr::Str(baseline_path().display().to_string()))
    }

    #[test]
    fn the_baseline_volume_loads_with_its_documented_size() {
        let v = load_volume(&baseline_path()).unwrap();
        assert_eq!(v.counts(), vec![51, 15, 15]);
        assert!(v.bases().iter().all(|b| b.degree() == 2));
        assert_eq!(v.bases()[0].knots().len(), 54);
        // A second load is the cached one.
        let w = load_volume(&baseline_path()).unwrap();
        assert!(Arc::ptr_eq(&v, &w));
        let e = load_volume(Path::new("/nonexistent/volume.json")).unwrap_err();
        assert!(e.to_string().contains("cannot read"), "{e}");
    }

    #[test]
    fn linear_maps_apply_to_batches() {
        // geometry.fit on [2, n, 3] equals the fit of each batch entry, its outputs
        // stacked; derivatives of the batched operator against central differences.
        let r = registry();
        // 60 points scattered through the parametric cube (golden-ratio sequences).
        let t: Vec<f64> = (0..60)
            .flat_map(|i| {
                let f = i as f64;
                [
                    (0.5 + f * 0.618034) % 1.0,
                    (0.2 + f * 0.414214) % 1.0,
                    (0.7 + f * 0.732051) % 1.0,
                ]
            })
            .collect();
        let a = attrs_with_volume()
            .with("points", Attr::Floats(t.clone()))
            .with("smoothing", Attr::Float(1e-3));
        let op = r.build("geometry.fit", &a).unwrap();
        let n = t.len() / 3;
        let item = |k: usize| -> Vec<f64> {
            (0..n * 3)
                .map(|i| ((i * 7 + k * 13) % 11) as f64 * 1e-3)
                .collect()
        };
        let batch: Vec<f64> = item(0).into_iter().chain(item(1)).collect();
        let shape = op.output_shapes(&[&Shape::new(&[2, n, 3])]).unwrap();
        let cp_shape = op.output_shapes(&[&Shape::new(&[n, 3])]).unwrap()[0].clone();
        let mut dims = vec![2];
        dims.extend_from_slice(cp_shape.dims());
        assert_eq!(shape[0], Shape::new(&dims));
        let run = |x: Vec<f64>, s: &[usize]| {
            let mut g = Graph::new();
            let v = g.input("x", Shape::new(s)).unwrap();
            let y = g.apply(op.clone(), &[v]).unwrap()[0];
            g.output("y", y).unwrap();
            let p = g.compile().unwrap();
            let out = p
                .evaluator()
                .eval(&[Tensor::new(Shape::new(s), x).unwrap()])
                .unwrap();
            out[0].data().to_vec()
        };
        let both = run(batch.clone(), &[2, n, 3]);
        let m = cp_shape.numel();
        assert_eq!(both[..m], run(item(0), &[n, 3])[..]);
        assert_eq!(both[m..], run(item(1), &[n, 3])[..]);
        // A wrong trailing shape names the expected one.
        let err = op
            .output_shapes(&[&Shape::new(&[2, n + 1, 3])])
            .unwrap_err();
        assert!(err.to_string().contains("for a batch"), "{err}");
        // Derivatives (evaluation: [2, 3 points, 3] -> [2, 3, 3]).
        let a = attrs_with_volume().with("points", Attr::Floats(t[..9].to_vec()));
        let op = r.build("geometry.evaluate", &a).unwrap();
        let v = load_volume(&baseline_path()).unwrap();
        let cp = control_points(&v);
        let mut two = cp.data().to_vec();
        two.extend(cp.data().iter().map(|x| 0.5 * x));
        let mut d = vec![2];
        d.extend_from_slice(cp.shape().dims());
        let x = Tensor::new(Shape::new(&d), two).unwrap();
        let rep = check_operator(op, &[x], &CheckOptions::default()).unwrap();
        eprintln!("{rep}");
        rep.verify_both_modes(1e-8, 1e-13).unwrap();
    }

    #[test]
    fn evaluate_operator_values_and_derivatives() {
        let r = registry();
        let t = vec![0.1, 0.2, 0.3, 0.5, 0.5, 0.5, 1.0, 0.0, 0.7, 0.0, 1.0, 1.0];
        let a = attrs_with_volume().with("points", Attr::Floats(t.clone()));
        let op = r.build("geometry.evaluate", &a).unwrap();
        let v = load_volume(&baseline_path()).unwrap();
        let cp = control_points(&v);
        let mut g = Graph::new();
        let x = g.input("cp", cp.shape().clone()).unwrap();
        let y = g.apply(op.clone(), &[x]).unwrap()[0];
        g.output("y", y).unwrap();
        let prog = g.compile().unwrap();
        let out = prog.evaluator().eval(std::slice::from_ref(&cp)).unwrap();
        for (i, p) in t.chunks(3).enumerate() {
            let e = v.evaluate(p);
            for c in 0..3 {
                assert!((out[0].data()[i * 3 + c] - e[c]).abs() < 1e-15);
            }
        }
        // Derivatives with respect to the control points (11475 x 3 inputs; a small
        // random perturbation keeps the check honest about every column).
        let rep = check_operator(op, &[cp], &CheckOptions::default()).unwrap();
        eprintln!("{rep}");
        rep.verify_both_modes(1e-8, 1e-13).unwrap();
        // A parametric derivative operator.
        let a = attrs_with_volume()
            .with("points", Attr::Floats(vec![0.3, 0.4, 0.6]))
            .with("derivative", Attr::Ints(vec![1, 0, 0]));
        let op = r.build("geometry.evaluate", &a).unwrap();
        let mut g = Graph::new();
        let x = g.input("cp", cp_shape(&v)).unwrap();
        let y = g.apply(op, &[x]).unwrap()[0];
        g.output("y", y).unwrap();
        let out = g
            .compile()
            .unwrap()
            .evaluator()
            .eval(&[control_points(&v)])
            .unwrap();
        let d = v.derivative(&[0.3, 0.4, 0.6], &[1, 0, 0]);
        assert!((out[0].data()[0] - d[0]).abs() < 1e-14);
    }

    #[test]
    fn bad_attributes_are_errors() {
        let r = registry();
        let e = r
            .build(
                "geometry.evaluate",
                &attrs_with_volume().with("points", Attr::Floats(vec![0.1, 0.2])),
            )
            .unwrap_err();
        assert!(e.to_string().contains("(u, v, w) triples"), "{e}");
        let e = r
            .build(
                "geometry.evaluate",
                &attrs_with_volume().with("points", Attr::Floats(vec![0.1, 1.2, 0.0])),
            )
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "geometry.evaluate: `points`: point 0 has parametric coordinate v = 1.2, outside [0, 1]"
        );
        let e = r
            .build(
                "geometry.volume",
                &Attrs::new().with("volume", Attr::Str("no/such/file.json".into())),
            )
            .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("geometry.volume: cannot read `no/such/file.json`"),
            "{e}"
        );
        let mut g = Graph::new();
        let x = g.input("cp", [3, 3]).unwrap();
        let op = r
            .build(
                "geometry.evaluate",
                &attrs_with_volume().with("points", Attr::Floats(vec![0.1, 0.2, 0.3])),
            )
            .unwrap();
        let e = g.apply(op, &[x]).unwrap_err().to_string();
        assert!(
            e.contains("the control points must have shape [51, 15, 15, 3]"),
            "{e}"
        );
    }
}

#[cfg(test)]
mod robustness {
    use super::*;
    use eel_runtime::check::Rng;
    use eel_runtime::{Graph, Mode};
    use std::panic::{AssertUnwindSafe, catch_unwind};

    fn candidates(kind: AttrKind) -> Vec<Attr> {
        match kind {
            AttrKind::Int => [0, 1, -1, 3, 7, i64::MAX, i64::MIN].map(Attr::Int).to_vec(),
            AttrKind::Float => [0.0, 2.5, -1.0, 0.003, f64::NAN, f64::INFINITY]
                .map(Attr::Float)
                .to_vec(),
            AttrKind::Bool => vec![Attr::Bool(true), Attr::Bool(false)],
            AttrKind::Str => vec![Attr::Str(String::new())],
            AttrKind::Path => vec![
                Attr::Str(String::new()),
                Attr::Str("/no/such/file.json".into()),
                Attr::Str(
                    baseline_path()
                        .with_file_name("README.md")
                        .display()
                        .to_string(),
                ),
            ],
            AttrKind::Ints => vec![
                Attr::Ints(vec![]),
                Attr::Ints(vec![2, 2]),
                Attr::Ints(vec![2, 3, 4]),
                Attr::Ints(vec![1, 0, 1]),
                Attr::Ints(vec![i64::MAX, 2, 2]),
                Attr::Ints(vec![-1, 2, 2]),
                Attr::Ints(vec![100_000, 100_000, 100_000]),
            ],
            AttrKind::Floats => vec![
                Attr::Floats(vec![]),
                Attr::Floats(vec![0.5, 0.5, 0.5]),
                Attr::Floats(vec![0.5, f64::NAN, 0.5]),
                Attr::Floats(vec![1e9]),
                Attr::Floats(vec![0.0, 1.0, 1.0, 1.0, 0.0, 0.0]),
            ],
        }
    }

    /// Every `geometry.*` operator, with every attribute varied alone over hostile values
    /// and inputs of right and wrong shapes and values: errors are fine, panics are not.
    #[test]
    fn no_geometry_operator_panics() {
        let r = crate::registry();
        let v = load_volume(&baseline_path()).unwrap();
        let good = Attrs::new().with("volume", Attr::Str(baseline_path().display().to_string()));
        let mut rng = Rng::new(5);
        let mut built = 0;
        for info in r.iter().filter(|i| i.name.starts_with("geometry.")) {
            let base: Attrs = info
                .attrs
                .iter()
                .fold(good.clone(), |a, s| match &s.default {
                    Some(d) => a.with(s.name, d.clone()),
                    None if s.name == "points" => a.with(s.name, Attr::Floats(vec![0.2, 0.4, 0.6])),
                    None => a,
                });
            let mut sets = vec![base.clone()];
            for s in &info.attrs {
                for c in candidates(s.kind) {
                    sets.push(base.clone().with(s.name, c));
                }
            }
            let n_in = info.inputs.max().unwrap_or(1);
            for attrs in &sets {
                let shapes: Vec<Vec<Shape>> = vec![
                    // The operator's own input shapes (control points, points, widths).
                    (0..n_in)
                        .map(|i| match (info.name.as_str(), i) {
                            ("geometry.sectional_ffd", 0) => Shape::new(&[4]),
                            ("geometry.sectional_ffd", _) => Shape::scalar(),
                            ("geometry.project", 1) | ("geometry.fit", 0) => Shape::new(&[1, 3]),
                            ("geometry.ffd", _) => Shape::new(&[2, 2, 2, 3]),
                            _ => cp_shape(&v),
                        })
                        .collect(),
                    (0..n_in).map(|_| Shape::new(&[3])).collect(),
                    (0..n_in + 1).map(|_| Shape::new(&[2, 3])).collect(),
                ];
                for s in shapes {
                    let result = catch_unwind(AssertUnwindSafe(|| {
                        let mut g = Graph::new();
                        let ins: Vec<_> = s
                            .iter()
                            .enumerate()
                            .map(|(i, sh)| g.input(&format!("x{i}"), sh.clone()).unwrap())
                            .collect();
                        let Ok(outs) = g.call(&r, &info.name, attrs, &ins) else {
                            return false;
                        };
                        for (j, o) in outs.iter().enumerate() {
                            g.output(&format!("y{j}"), *o).unwrap();
                        }
                        let Ok(prog) = g.compile() else { return true };
                        let mut ev = prog.evaluator();
                        for values in [0.3, f64::NAN, 1e6] {
                            let x: Vec<Tensor> = s
                                .iter()
                                .map(|sh| {
                                    if sh == &cp_shape(&v) && values == 0.3 {
                                        control_points(&v)
                                    } else {
                                        let mut t = rng.tensor(sh.clone(), 0.0, 0.1);
                                        if !values.is_nan() || rng.uniform(0.0, 1.0) < 0.5 {
                                            t.data_mut()[0] = values;
                                        }
                                        t
                                    }
                                })
                                .collect();
                            let _ = ev.eval(&x);
                            let wrt: Vec<usize> = (0..x.len()).collect();
                            let of: Vec<usize> = (0..outs.len()).collect();
                            // Both modes where the Jacobian is small (reverse mode is one
                            // sweep per output, forward mode one per input).
                            if outs.iter().all(|o| g.shape(*o).unwrap().numel() <= 400) {
                                let _ = ev.jacobian(&x, &wrt, &of, Mode::Reverse);
                                if x.iter().all(|t| t.numel() <= 400) {
                                    let _ = ev.jacobian(&x, &wrt, &of, Mode::Forward);
                                }
                            }
                        }
                        true
                    }));
                    match result {
                        Ok(true) => built += 1,
                        Ok(false) => {}
                        Err(_) => {
                            panic!("`{}` panicked with {attrs:?} and inputs {s:?}", info.name)
                        }
                    }
                }
            }
        }
        assert!(built > 50, "only {built} operators built");
    }
}
