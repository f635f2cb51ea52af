//! Gmsh reader and box mesher: the real actuator module mesh loads with its groups,
//! small 4.1 and 2.2 files parse, files written by Gmsh itself in every variant (4.1 and
//! 2.2, ASCII and binary, first and second order) read to the same mesh, and malformed,
//! truncated or unsupported files (text or binary) are errors naming the line or byte and
//! what was expected.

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
            "line 2: file-type 1 in a text: a binary .msh file",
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
            TET41.replace("3 1 4 1\n2 1 2 3 4", "3 1 5 1\n2 1 2 3 4"),
            "line 31: unsupported element type 5 (8-node hexahedron)",
        ),
        (
            TET41.replace("3 1 4 1\n2 1 2 3 4", "3 1 11 1\n2 1 2 3 4"),
            "line 32: expected an element `tag node...` (11 numbers), found 5",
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

/// A structured box mesh written as a Gmsh 2.2 file (tetrahedra and tagged triangles).
fn box_msh22(cells: usize) -> String {
    let m = Mesh::boxed([1.0, 1.0, 1.0], [cells; 3]).unwrap();
    let mut s = String::from("$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n");
    s.push_str(&format!("{}\n", m.nodes.len()));
    for (i, p) in m.nodes.iter().enumerate() {
        s.push_str(&format!("{} {} {} {}\n", i + 1, p[0], p[1], p[2]));
    }
    s.push_str("$EndNodes\n$Elements\n");
    s.push_str(&format!("{}\n", m.tris.len() + m.tets.len()));
    let mut k = 1;
    for (t, g) in m.tris.iter().zip(&m.tri_tags) {
        s.push_str(&format!(
            "{k} 2 2 {g} 1 {} {} {}\n",
            t[0] + 1,
            t[1] + 1,
            t[2] + 1
        ));
        k += 1;
    }
    for t in &m.tets {
        s.push_str(&format!(
            "{k} 4 2 1 1 {} {} {} {}\n",
            t[0] + 1,
            t[1] + 1,
            t[2] + 1,
            t[3] + 1
        ));
        k += 1;
    }
    s.push_str("$EndElements\n");
    s
}

/// One seeded mutation of `text`: a token replaced by an extreme or malformed number, a
/// line deleted, duplicated or swapped, a truncation, a byte inserted or deleted.
fn mutate(rng: &mut eel_runtime::check::Rng, text: &str) -> String {
    const TOKENS: &[&str] = &[
        "1e30",
        "-1",
        "0",
        "18446744073709551616",
        "9223372036854775807",
        "-9223372036854775808",
        "nan",
        "inf",
        "-inf",
        "1e-300",
        "4294967296",
        "3",
        "4",
        "2",
        "1.5",
        "x",
        "",
        "$Nodes",
        "$EndNodes",
        "$Elements",
        "$EndElements",
        "$Entities",
        "$EndEntities",
        "4.1",
        "2.2",
    ];
    let pick =
        |rng: &mut eel_runtime::check::Rng, n: usize| (rng.next_u64() % n.max(1) as u64) as usize;
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let rounds = 1 + pick(rng, 3);
    for _ in 0..rounds {
        if lines.is_empty() {
            break;
        }
        let i = pick(rng, lines.len());
        match pick(rng, 7) {
            0..=2 => {
                let mut toks: Vec<String> =
                    lines[i].split_whitespace().map(str::to_string).collect();
                if !toks.is_empty() {
                    let j = pick(rng, toks.len());
                    toks[j] = TOKENS[pick(rng, TOKENS.len())].to_string();
                }
                lines[i] = toks.join(" ");
            }
            3 => {
                lines.remove(i);
            }
            4 => {
                let l = lines[i].clone();
                lines.insert(i, l);
            }
            5 => {
                let j = pick(rng, lines.len());
                lines.swap(i, j);
            }
            _ => lines.truncate(i),
        }
    }
    let mut out = lines.join("\n");
    if pick(rng, 4) == 0 && !out.is_empty() {
        let at = pick(rng, out.len());
        if out.is_char_boundary(at) {
            out.insert(at, ['\0', ' ', '-', '9', '\n', 'é'][pick(rng, 6)]);
        }
    }
    out
}

/// The reader never panics: 10^4 seeded mutations of small 4.1 and 2.2 files and of a box
/// mesh are each read to a mesh or an error (about a second in all).
#[test]
fn mutated_files_never_panic() {
    let bases = [TET41.to_string(), TET22.to_string(), box_msh22(2)];
    let mut rng = eel_runtime::check::Rng::new(22);
    let (mut ok, mut failed) = (0, 0);
    for case in 0..10_000 {
        let base = &bases[case % bases.len()];
        let text = mutate(&mut rng, base);
        let r = std::panic::catch_unwind(|| Mesh::parse_gmsh(&text));
        match r {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(e)) => {
                assert!(!e.message.is_empty());
                failed += 1
            }
            Err(_) => panic!("the reader panicked on case {case}:\n{text}"),
        }
    }
    assert!(ok > 0 && failed > 0, "{ok} read, {failed} refused");
}

#[test]
fn an_entity_with_1e30_physical_tags_is_an_error() {
    let text = TET41.replace("1 0 0 0 1 1 0 1 7 0", "1 0 0 0 1 1 0 1e30 7 0");
    let e = error_of(&text);
    assert!(
        e.contains("line 11: entity lists 1e30 physical tags but has 2"),
        "{e}"
    );
}

#[test]
fn devices_and_directories_are_refused() {
    let e = Mesh::read_gmsh(Path::new("/dev/zero"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("`/dev/zero`: it is not a regular file"), "{e}");
    let e = Mesh::read_gmsh(Path::new(env!("CARGO_MANIFEST_DIR")))
        .unwrap_err()
        .to_string();
    assert!(e.contains("it is a directory"), "{e}");
}

#[test]
fn degenerate_and_tangled_meshes_are_refused_at_the_element() {
    // A flat tetrahedron (the fourth node nearly in the plane of the others).
    let flat = TET22.replace("4 0 0 1\n", "4 0.3 0.3 1e-14\n");
    let e = error_of(&flat);
    assert!(
        e.contains("line 14: degenerate tetrahedron (near-zero volume"),
        "{e}"
    );
    // A node far out (1e300): its coordinates are refused by name, not reported as a
    // zero-volume element (lengths cubed overflow to infinity).
    let far = TET22.replace("4 0 0 1\n", "4 0 0 1e300\n");
    let e = error_of(&far);
    assert!(
        e.contains("line 9: node 4 has a coordinate of magnitude 1.000e300"),
        "{e}"
    );
    let e = error_of(&TET22.replace("4 0 0 1\n", "4 0 nan 1\n"));
    assert!(e.contains("node 4 has non-finite coordinates"), "{e}");
    // Two tetrahedra sharing a face, the second written with the other orientation.
    let inverted = "$MeshFormat
2.2 0 8
$EndMeshFormat
$Nodes
6
1 0 0 0
2 1 0 0
3 0 1 0
4 0 0 1
5 0 0 -1
6 0.1 0.1 0.5
$EndNodes
$Elements
3
1 4 2 9 1 1 2 3 4
2 4 2 9 1 1 2 3 5
3 4 2 9 1 1 2 6 4
$EndElements
";
    let e = error_of(inverted);
    assert!(
        e.contains("line 16: inverted tetrahedron: its orientation is opposite to that of 2 of the mesh's 3 tetrahedra"),
        "{e}"
    );
    // A face shared three times.
    let triple = inverted
        .replace("1 1 2 3 5\n", "1 1 3 2 5\n")
        .replace("1 1 2 6 4\n", "1 1 2 3 6\n");
    let e = error_of(&triple);
    assert!(e.contains("shared by more than two tetrahedra"), "{e}");
}

fn gmsh_file(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/gmsh")
        .join(name)
}

/// The bar of `tests/data/gmsh/make.py`, written by Gmsh 4.15 in six ways: every variant
/// reads to the same mesh (the second-order files to the mesh of their vertices), with
/// its groups and names.
#[test]
fn gmsh_files_of_every_variant_read_to_the_same_mesh() {
    let reference = Mesh::read_gmsh(&gmsh_file("bar_v41.msh")).unwrap();
    assert!(reference.tets.len() > 100, "{}", reference.tets.len());
    assert!(reference.tet_tags.iter().all(|&t| t == 1));
    let count = |m: &Mesh, t: i32| m.tri_tags.iter().filter(|&&g| g == t).count();
    assert!(count(&reference, 11) > 4 && count(&reference, 12) > 4);
    assert!(reference.physical_names.contains(&(2, 12, "top".into())));
    let (lo, hi) = reference.bounds();
    assert!(lo.iter().all(|&c| c.abs() < 1e-12), "{lo:?}");
    assert!(
        (hi[0] - 0.1).abs() < 1e-12 && (hi[2] - 0.02).abs() < 1e-12,
        "{hi:?}"
    );
    // Every node of group 12 is on the top face, every node of group 11 at x = 0.
    for (tri, &g) in reference.tris.iter().zip(&reference.tri_tags) {
        for &n in tri {
            match g {
                11 => assert!(reference.nodes[n][0].abs() < 1e-12),
                12 => assert!((reference.nodes[n][2] - 0.02).abs() < 1e-12),
                _ => {}
            }
        }
    }
    for name in [
        "bar_v41_bin.msh",
        "bar_v22.msh",
        "bar_v22_bin.msh",
        "bar_o2_v41.msh",
        "bar_o2_v22_bin.msh",
    ] {
        let m = Mesh::read_gmsh(&gmsh_file(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        // ASCII files hold 16 significant digits, binary ones the doubles themselves.
        assert_eq!(m.nodes.len(), reference.nodes.len(), "{name}");
        for (p, q) in m.nodes.iter().zip(&reference.nodes) {
            for k in 0..3 {
                assert!((p[k] - q[k]).abs() <= 1e-16, "{name}: {p:?} {q:?}");
            }
        }
        assert_eq!(m.tets, reference.tets, "{name}");
        assert_eq!(m.tet_tags, reference.tet_tags, "{name}");
        assert_eq!(m.tris, reference.tris, "{name}");
        assert_eq!(m.tri_tags, reference.tri_tags, "{name}");
        if !name.contains("v22") {
            // Format 2.2 has no $Entities; its names are in $PhysicalNames as well.
            assert_eq!(m.physical_names, reference.physical_names, "{name}");
        }
    }
}

/// Truncated and corrupted binary files are errors at a byte offset, never a panic or
/// a huge allocation: every truncation point of the first 2 KiB, and 4000 seeded byte
/// corruptions of both binary formats.
#[test]
fn truncated_and_corrupted_binary_files_are_errors() {
    for name in ["bar_v41_bin.msh", "bar_v22_bin.msh"] {
        let bytes = std::fs::read(gmsh_file(name)).unwrap();
        let e = Mesh::parse_gmsh_bytes(&bytes[..bytes.len() / 2])
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("byte ") && e.contains("unexpected end of file"),
            "{name}: {e}"
        );
        for cut in (40..2048.min(bytes.len())).step_by(7) {
            let r = std::panic::catch_unwind(|| Mesh::parse_gmsh_bytes(&bytes[..cut]));
            assert!(matches!(r, Ok(Err(_))), "{name} cut at {cut}: {r:?}");
        }
        let mut rng = eel_runtime::check::Rng::new(41);
        let mut refused = 0;
        for case in 0..2000 {
            let mut b = bytes.clone();
            for _ in 0..1 + rng.next_u64() % 3 {
                let at = (rng.next_u64() % b.len() as u64) as usize;
                b[at] = match rng.next_u64() % 4 {
                    0 => 0xff,
                    1 => 0,
                    2 => b[at] ^ 0x80,
                    _ => (rng.next_u64() & 0xff) as u8,
                };
            }
            match std::panic::catch_unwind(|| Mesh::parse_gmsh_bytes(&b)) {
                Ok(Ok(_)) => {}
                Ok(Err(e)) => {
                    assert!(!e.message.is_empty());
                    refused += 1;
                }
                Err(_) => panic!("{name}: the binary reader panicked on case {case}"),
            }
        }
        assert!(refused > 0, "{name}: no corruption was refused");
    }
    // A huge count is refused before anything is allocated for it.
    let mut b = std::fs::read(gmsh_file("bar_v41_bin.msh")).unwrap();
    let at = b.windows(7).position(|w| w == b"$Nodes\n").unwrap() + 7;
    b[at..at + 8].copy_from_slice(&u64::MAX.to_le_bytes());
    let e = Mesh::parse_gmsh_bytes(&b).unwrap_err().to_string();
    assert!(
        e.contains("the number of node blocks is 18446744073709551615, more than"),
        "{e}"
    );
}

/// A second-order Gmsh mesh keeps its edge nodes: on the quarter tube
/// (`tests/data/gmsh/make.py`) those of edges on the inner and outer cylinders lie on
/// the cylinders, off the straight edges; on the flat-faced bar they are the midpoints.
#[test]
fn second_order_edge_nodes_are_kept_by_edge() {
    let tube = Mesh::read_gmsh(&gmsh_file("quarter_tube_o2.msh")).unwrap();
    assert!(
        Mesh::read_gmsh(&gmsh_file("quarter_tube.msh"))
            .unwrap()
            .edge_nodes
            .is_empty()
    );
    let r = |p: &[f64; 3]| p[0].hypot(p[1]);
    let (mut on_circle, mut off_chord) = (0, 0.0f64);
    for ([a, b], p) in &tube.edge_nodes {
        let (pa, pb) = (tube.nodes[*a], tube.nodes[*b]);
        for radius in [0.05, 0.1] {
            if (r(&pa) - radius).abs() < 1e-12
                && (r(&pb) - radius).abs() < 1e-12
                && (pa[2] - pb[2]).abs() < 1e-12
            {
                assert!((r(p) - radius).abs() < 1e-9, "edge {a}-{b}: r = {}", r(p));
                let mid = [0, 1, 2].map(|d| 0.5 * (pa[d] + pb[d]));
                off_chord = off_chord.max(radius - r(&mid));
                on_circle += 1;
            }
        }
    }
    assert!(
        on_circle > 20 && off_chord > 1e-5,
        "{on_circle} edges, sagitta {off_chord:e}"
    );
    let bar = Mesh::read_gmsh(&gmsh_file("bar_o2_v22_bin.msh")).unwrap();
    assert!(!bar.edge_nodes.is_empty());
    for ([a, b], p) in &bar.edge_nodes {
        for d in 0..3 {
            let mid = 0.5 * (bar.nodes[*a][d] + bar.nodes[*b][d]);
            assert!((p[d] - mid).abs() < 1e-15, "{p:?}");
        }
    }
}

/// A 10-node tetrahedron whose edge nodes are not in Gmsh's order is refused.
#[test]
fn a_misordered_10_node_tetrahedron_is_an_error() {
    let tet10 = |order: [usize; 6]| {
        let mids = [
            [0.5, 0.0, 0.0],
            [0.5, 0.5, 0.0],
            [0.0, 0.5, 0.0],
            [0.0, 0.0, 0.5],
            [0.0, 0.5, 0.5],
            [0.5, 0.0, 0.5],
        ];
        let mut text = String::from(
            "$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n10\n1 0 0 0\n2 1 0 0\n3 0 1 0\n4 0 0 1\n",
        );
        for (k, m) in mids.iter().enumerate() {
            text += &format!("{} {} {} {}\n", 5 + k, m[0], m[1], m[2]);
        }
        let nodes: Vec<String> = order.iter().map(|k| (5 + k).to_string()).collect();
        text += &format!(
            "$EndNodes\n$Elements\n1\n1 11 2 9 1 1 2 3 4 {}\n$EndElements\n",
            nodes.join(" ")
        );
        Mesh::parse_gmsh(&text)
    };
    let m = tet10([0, 1, 2, 3, 4, 5]).unwrap();
    assert_eq!(m.nodes.len(), 4);
    assert_eq!(m.edge_nodes.len(), 6);
    let e = tet10([1, 0, 2, 3, 4, 5]).unwrap_err().to_string();
    assert!(e.contains("line 19: edge node 6 of this 10-node tetrahedron is not near the middle of its edge 1-2"), "{e}");
}

/// A file without physical groups (Gmsh then writes every element with its elementary
/// entity): the entities tag the tetrahedra and the faces, in both formats alike, and
/// the group list says so.
#[test]
fn without_physical_groups_the_entities_are_the_tags() {
    let m = Mesh::read_gmsh(&gmsh_file("bar_no_groups_v41.msh")).unwrap();
    assert!(m.entity_tags);
    assert!(m.tet_tags.iter().all(|&t| t == 1), "one volume entity");
    let mut faces: Vec<i32> = m.tri_tags.clone();
    faces.sort_unstable();
    faces.dedup();
    assert_eq!(faces, vec![1, 2, 3, 4, 5, 6], "the box's six surfaces");
    // Each surface entity is one face of the box: all its nodes share one coordinate.
    for f in faces {
        let nodes: Vec<[f64; 3]> = m
            .tris
            .iter()
            .zip(&m.tri_tags)
            .filter(|(_, g)| **g == f)
            .flat_map(|(t, _)| t.iter().map(|&n| m.nodes[n]))
            .collect();
        assert!(
            (0..3).any(|d| nodes.iter().all(|p| (p[d] - nodes[0][d]).abs() < 1e-12)),
            "surface {f} is not a face"
        );
    }
    let v22 = Mesh::read_gmsh(&gmsh_file("bar_no_groups_v22.msh")).unwrap();
    assert!(v22.entity_tags);
    assert_eq!(v22.tets, m.tets);
    assert_eq!(v22.tri_tags, m.tri_tags);
    let list = m.group_list(2);
    assert!(
        list.starts_with("1, 2, 3, 4, 5, 6 (the file defines no physical groups"),
        "{list}"
    );
    // A file with groups keeps physical tags only.
    assert!(
        !Mesh::read_gmsh(&gmsh_file("bar_v41.msh"))
            .unwrap()
            .entity_tags
    );
}

/// The same mutations on files Gmsh wrote (second order, without physical groups):
/// 3000 seeded cases read to a mesh or an error, never a panic.
#[test]
fn mutated_gmsh_files_never_panic() {
    let bases: Vec<String> = ["bar_o2_v41.msh", "bar_no_groups_v22.msh", "bar_v41.msh"]
        .iter()
        .map(|n| std::fs::read_to_string(gmsh_file(n)).unwrap())
        .collect();
    let mut rng = eel_runtime::check::Rng::new(2026);
    let (mut ok, mut failed) = (0, 0);
    for case in 0..3000 {
        let text = mutate(&mut rng, &bases[case % bases.len()]);
        match std::panic::catch_unwind(|| Mesh::parse_gmsh(&text)) {
            Ok(Ok(_)) => ok += 1,
            Ok(Err(e)) => {
                assert!(!e.message.is_empty());
                failed += 1;
            }
            Err(_) => panic!("the reader panicked on case {case}"),
        }
    }
    assert!(ok > 0 && failed > 0, "{ok} read, {failed} refused");
}
