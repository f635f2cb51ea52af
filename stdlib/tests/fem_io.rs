//! `fem.nodes`, `fem.csv`, the registry entries and the VTK export of `fem.solve`.

use eel_runtime::{Attr, Attrs, Graph, Tensor};

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("eel_fem_io_{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn the_registry_has_the_fem_operators() {
    let r = eel_stdlib::registry();
    let info = r.get("fem.solve").unwrap();
    assert_eq!(info.outputs, vec!["displacement", "angle", "work"]);
    assert!(r.get("fem.nodes").is_ok() && r.get("fem.csv").is_ok());
    let e = r.build("fem.csv", &Attrs::new()).unwrap_err().to_string();
    assert_eq!(e, "fem.csv: missing required attribute `file` (path)");
}

#[test]
fn fem_nodes_gives_scaled_coordinates() {
    let r = eel_stdlib::registry();
    let mut g = Graph::new();
    let attrs = Attrs::new()
        .with("box", Attr::Floats(vec![2.0, 1.0, 1.0]))
        .with("cells", Attr::Ints(vec![2, 1, 1]))
        .with("length_scale", Attr::Float(0.5));
    let x = g.call(&r, "fem.nodes", &attrs, &[]).unwrap()[0];
    g.output("x", x).unwrap();
    let prog = g.compile().unwrap();
    let out = prog.evaluator().eval(&[]).unwrap();
    assert_eq!(out[0].dims(), &[12, 3]);
    assert_eq!(&out[0].data()[3..6], &[0.5, 0.0, 0.0]);
    assert_eq!(&out[0].data()[33..36], &[1.0, 0.5, 0.5]);
    let e = r
        .build(
            "fem.nodes",
            &Attrs::new().with("box", Attr::Floats(vec![1.0, 1.0])),
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("a box mesh needs `box = [Lx, Ly, Lz]`"), "{e}");
}

#[test]
fn fem_csv_reads_tables_and_rejects_bad_ones() {
    let r = eel_stdlib::registry();
    let read = |text: &str| {
        let p = tmp("t.csv");
        std::fs::write(&p, text).unwrap();
        let attrs = Attrs::new().with("file", Attr::Str(p.display().to_string()));
        r.build("fem.csv", &attrs).map(|op| {
            let shape = op.output_shapes(&[]).unwrap().remove(0);
            let mut out = vec![Tensor::full(shape, f64::NAN)];
            op.forward(&[], &mut out, false).unwrap();
            out.remove(0)
        })
    };
    let t = read("# comment\np,angle\n1, 2\n3,4.5\n").unwrap();
    assert_eq!(t.dims(), &[2, 2]);
    assert_eq!(t.data(), &[1.0, 2.0, 3.0, 4.5]);
    let e = read("1,2\n3\n").unwrap_err().to_string();
    assert!(e.contains("line 2: expected 2 values, found 1"), "{e}");
    let e = read("1,2\nx,y\n").unwrap_err().to_string();
    assert!(
        e.contains("line 2: expected comma-separated numbers, found `x,y`"),
        "{e}"
    );
    let e = read("a,b\n").unwrap_err().to_string();
    assert!(e.contains("holds no rows of numbers"), "{e}");
}

#[test]
fn fem_solve_writes_a_vtk_file_of_the_deformed_mesh() {
    let r = eel_stdlib::registry();
    let path = tmp("bar.vtk");
    let mesh = || {
        Attrs::new()
            .with("box", Attr::Floats(vec![4.0, 1.0, 1.0]))
            .with("cells", Attr::Ints(vec![2, 1, 1]))
    };
    let attrs = mesh()
        .with("plus", Attr::Ints(vec![5]))
        .with("fix_tags", Attr::Ints(vec![1]))
        .with("vtk", Attr::Str(path.display().to_string()));
    let mut g = Graph::new();
    let x = g.call(&r, "fem.nodes", &mesh(), &[]).unwrap()[0];
    let mu = g.input("mu", [1]).unwrap();
    let lam = g.input("lam", [1]).unwrap();
    let p = g.input("p", []).unwrap();
    let out = g.call(&r, "fem.solve", &attrs, &[x, mu, lam, p]).unwrap();
    g.output("u", out[0]).unwrap();
    let prog = g.compile().unwrap();
    let res = prog
        .evaluator()
        .eval(&[
            Tensor::vector(&[1e5]),
            Tensor::vector(&[3e5]),
            Tensor::scalar(2e3),
        ])
        .unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.starts_with("# vtk DataFile Version 3.0\n"));
    assert!(text.contains("POINTS 12 double\n"));
    assert!(text.contains("CELLS 12 60\n"));
    assert!(text.contains("VECTORS displacement double\n"));
    assert!(text.contains("TENSORS cauchy_stress double\n"));
    assert!(text.contains("SCALARS von_mises double 1\n"));
    // The points are the deformed positions.
    let lines: Vec<&str> = text.lines().collect();
    let i = lines.iter().position(|l| *l == "POINTS 12 double").unwrap();
    let last: Vec<f64> = lines[i + 12]
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    let u = &res[0].data()[33..36];
    assert!((last[0] - (4.0 + u[0])).abs() < 1e-12 && (last[2] - (1.0 + u[2])).abs() < 1e-12);
    assert!(u[2] > 0.0, "+p on z = 0 pushes the bar up: {u:?}");
}
