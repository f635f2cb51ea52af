//! Gmsh reader and box mesher: the real actuator module mesh loads with its groups,
//! small 4.1 and 2.2 files parse, and malformed or unsupported files are errors naming
//! the line and what was expected.

use eel_stdlib::fem::Mesh;
use eel_stdlib::fem::mesh::signed_volume;
use std::path::Path;

fn module_path() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/eel/data/actuator_module.msh")
}

/// One tetrahedron with a tagged face, format 4.1.
const TET41: &str = "$MeshFormat
4.1 0 8
$EndMeshFormat
$PhysicalNames
2
2 7 \"face\"
3 9 \"body\"
$EndPhysicalNames
$Entities
0 0 1 1
1 0 0 0 1 1 0 1 7 0
1 0 0 0 1 1 1 1 9 1 1
$EndEntities
$Nodes
2 4 1 4
2 1 0 3
1
2
3
0 0 0
1 0 0
0 1 0
3 1 0 1
4
0 0 1
$EndNodes
$Elements
2 2 1 2
2 1 2 1
1 1 3 2
3 1 4 1
2 1 2 3 4
$EndElements
";

/// The same in format 2.2 (tet written with negative orientation).
const TET22: &str = "$MeshFormat
2.2 0 8
$EndMeshFormat
$Nodes
4
1 0 0 0
2 1 0 0
3 0 1 0
4 0 0 1
$EndNodes
$Elements
2
1 2 2 7 1 1 3 2
2 4 2 9 1 1 3 2 4
$EndElements
";

#[test]
fn the_actuator_module_mesh_loads() {
    let t0 = std::time::Instant::now();
    let m = Mesh::read_gmsh(&module_path()).unwrap();
    println!("read in {:.3} s", t0.elapsed().as_secs_f64());
    assert_eq!(m.nodes.len(), 10_907);
    assert_eq!(m.tets.len(), 47_020);
    let count = |t: i32| m.tri_tags.iter().filter(|&&g| g == t).count();
    assert_eq!(count(507), 4056);
    assert_eq!(count(509), 3860);
    assert!(m.tet_tags.iter().all(|&t| t == 508));
    assert!(
        m.physical_names
            .contains(&(2, 507, "left_chamber_inner_surfaces".into()))
    );
    let (lo, hi) = m.bounds();
    assert!(
        (lo[0] - 0.0).abs() < 1e-9 && (hi[0] - 80.0).abs() < 1e-9,
        "{lo:?} {hi:?}"
    );
    assert!(m.tets.iter().all(|t| signed_volume(&m.nodes, t) > 0.0));
    // The chambers lie on either side of the centre plate (|z| <= 1.5 mm).
    let zs = |t: i32| {
        m.tris
            .iter()
            .zip(&m.tri_tags)
            .filter(|(_, g)| **g == t)
            .flat_map(|(tri, _)| tri.iter().map(|&n| m.nodes[n][2]))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), z| {
                (a.min(z), b.max(z))
            })
    };
    let (l, r) = (zs(507), zs(509));
    assert!(l.1 <= -1.5 + 1e-9 && r.0 >= 1.5 - 1e-9, "{l:?} {r:?}");
}

#[test]
fn small_files_in_both_formats() {
    for (text, label) in [(TET41, "4.1"), (TET22, "2.2")] {
        let m = Mesh::parse_gmsh(text).unwrap_or_else(|e| panic!("{label}: {e}"));
        assert_eq!(m.nodes.len(), 4, "{label}");
        assert_eq!(m.tets.len(), 1, "{label}");
        assert_eq!(m.tet_tags, vec![9], "{label}");
        assert_eq!(m.tri_tags, vec![7], "{label}");
        assert_eq!(m.tris, vec![[0, 2, 1]], "{label}");
        // Oriented positively even where the file's order is not.
        assert!(signed_volume(&m.nodes, &m.tets[0]) > 0.0, "{label}");
    }
}

fn error_of(text: &str) -> String {
    Mesh::parse_gmsh(text).unwrap_err().to_string()
}

#[test]
fn malformed_and_unsupported_files_are_clear_errors() {
    let cases: Vec<(String, &str)> = vec![
        (
            TET41.replace("$MeshFormat", "MeshFormat"),
            "line 1: expected `$MeshFormat`, found `MeshFormat`",
        ),
        (
            TET41.replace("4.1 0 8", "4.1 1 8"),
            "line 2: binary .msh files are not supported",
        ),
        (
            TET41.replace("4.1 0 8", "3.0 0 8"),
            "line 2: unsupported .msh version 3.0",
        ),
        (
            TET41.replace("0 1 0\n3 1 0 1", "0 one 0\n3 1 0 1"),
            "line 22: expected node coordinates `x y z`, found `one`",
        ),
        (
            TET41.replace("2 1 2 3 4\n", "2 1 2 3\n"),
            "line 32: expected an element `tag node...` (5 numbers), found 4",
        ),
        (
            TET41.replace("3 1 4 1\n2 1 2 3 4", "3 1 11 1\n2 1 2 3 4"),
            "line 31: unsupported element type 11 (10-node tetrahedron)",
        ),
        (
            TET41.replace("2 1 2 3 4\n", "2 1 2 3 5\n"),
            "line 32: element refers to node 5, which is not in $Nodes",
        ),
        (
            TET41.replace("$EndElements\n", ""),
            "line 32: unexpected end of file, expected $EndElements",
        ),
        (
            TET41.replace("2 4 1 4\n", "2 5 1 4\n"),
            "the header announces 5 nodes but the blocks hold 4",
        ),
        (
            TET22.replace("2 4 2 9 1 1 3 2 4", "2 4 2 9 1 1 3 2"),
            "line 14: expected 9 numbers for a 4-node tetrahedron, found 8",
        ),
        (
            TET22.replace("4 0 0 1", "4 0 0 0"),
            "line 14: degenerate tetrahedron",
        ),
        (
            TET22.replace("2 4 2 9 1 1 3 2 4", "2 5 2 9 1 1 3 2 4 5 6 7 8"),
            "unsupported element type 5 (8-node hexahedron)",
        ),
        (
            "".to_string(),
            "unexpected end of file, expected $MeshFormat",
        ),
    ];
    for (text, want) in cases {
        let e = error_of(&text);
        assert!(e.contains(want), "expected `{want}` in `{e}`");
    }
    // A file with only triangles has no volume mesh.
    let only_tris = TET22.replace(
        "2\n1 2 2 7 1 1 3 2\n2 4 2 9 1 1 3 2 4",
        "1\n1 2 2 7 1 1 3 2",
    );
    assert!(
        error_of(&only_tris).contains("no tetrahedra"),
        "{}",
        error_of(&only_tris)
    );
    // A missing file names the path.
    let e = Mesh::read_gmsh(Path::new("/nonexistent/x.msh"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot read `/nonexistent/x.msh`"), "{e}");
}

#[test]
fn the_box_mesher_is_conforming_and_tagged() {
    let m = Mesh::boxed([2.0, 1.0, 0.5], [4, 2, 1]).unwrap();
    assert_eq!(m.nodes.len(), 5 * 3 * 2);
    assert_eq!(m.tets.len(), 6 * 8);
    let vol: f64 = m
        .tets
        .iter()
        .map(|t| signed_volume(&m.nodes, t) / 6.0)
        .sum();
    assert!((vol - 1.0).abs() < 1e-12, "{vol}");
    assert!(m.tets.iter().all(|t| signed_volume(&m.nodes, t) > 0.0));
    // Conforming: every interior face is shared by exactly two tetrahedra, so the
    // boundary faces cover the box surface 2 (2*1 + 2*0.5 + 1*0.5) = 7 exactly.
    let area: f64 = m
        .tris
        .iter()
        .map(|t| {
            let p = t.map(|n| m.nodes[n]);
            let a = eel_stdlib::fem::kernel::area_vector(&p);
            (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
        })
        .sum();
    assert!((area - 7.0).abs() < 1e-12, "{area}");
    for tag in 1..=6 {
        assert!(m.tri_tags.contains(&tag));
    }
    assert!(Mesh::boxed([1.0, 1.0, 0.0], [1, 1, 1]).is_err());
    assert!(Mesh::boxed([1.0, 1.0, 1.0], [1, 0, 1]).is_err());
}
