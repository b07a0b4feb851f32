//! Shape loading: real Bennu models, malformed files, format round trips, procedural body.

mod common;

use bennunet::shape::{self, LengthUnit, Mesh, ShapeError, Topology, procedural};
use std::collections::HashMap;
use std::path::Path;

fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Every edge shared by exactly two faces, in opposite directions.
fn assert_closed(m: &Mesh) {
    let mut e: HashMap<(u32, u32), i32> = HashMap::new();
    for f in &m.faces {
        for k in 0..3 {
            let (a, b) = (f[k], f[(k + 1) % 3]);
            *e.entry((a, b)).or_default() += 1;
        }
    }
    for (&(a, b), &n) in &e {
        assert_eq!(n, 1, "edge {a}-{b} used {n} times in one direction");
        assert_eq!(e.get(&(b, a)), Some(&1), "edge {a}-{b} has no opposite");
    }
}

#[test]
fn real_bennu_models_have_bennus_volume() {
    let Some(dd) = common::data_dir() else { return };
    // (file, referenced vertices, faces, volume km^3 from SOURCES.md)
    let models = [
        ("bennu/shape/bennu_radar_nolan2013_101955bennu.obj", 1348, 2692, 0.06227),
        ("bennu/shape/g_12570mm_alt_obj_0000n00000_v014.obj", 6146, 12288, 0.06084),
        ("bennu/shape/g_12580mm_spc_obj_0000n00000_v020_noComments.obj", 6146, 12288, 0.06165),
        ("bennu/shape/bennu_spov54_49k_from_celestia.obj", 24578, 49152, 0.06163),
        ("bennu/shape/bennu_ola_decimated_218k_decoded.ply", 109376, 218776, 0.06133),
    ];
    for (file, nv, nf, vol) in models {
        let m = shape::load(&dd.join(file), LengthUnit::Auto).unwrap();
        let km3 = m.volume_m3() * 1e-9;
        assert_eq!((m.vertices.len(), m.faces.len()), (nv, nf), "{file}");
        assert!((km3 - vol).abs() < 5e-5, "{file}: {km3} km^3, SOURCES.md says {vol}");
        // The published Bennu volume is 0.0615 km^3; every model is within 2 % of it.
        assert!((km3 / 0.0615 - 1.0).abs() < 0.02, "{file}: {km3}");
        // Metres: Bennu is about 565 m across; the origin is within a few m of the centroid.
        let s = m.stats();
        assert!(s.extent_m[0] > 540.0 && s.extent_m[0] < 580.0, "{file}: extent {:?}", s.extent_m);
        assert!(nalgebra::Vector3::from(s.centroid_m).norm() < 3.0, "{file}: centroid {:?}", s.centroid_m);
    }
}

#[test]
fn icq_obj_drops_unreferenced_seam_vertices_and_stays_closed() {
    let Some(dd) = common::data_dir() else { return };
    let m = shape::load(&dd.join("bennu/shape/g_12570mm_alt_obj_0000n00000_v014.obj"), LengthUnit::Km).unwrap();
    assert!(m.notes.iter().any(|n| n.contains("dropped 388 unreferenced")), "{:?}", m.notes);
    assert_closed(&m);
    // Euler characteristic of a genus-0 surface: V - E + F = 2.
    assert_eq!(m.vertices.len() as i64 - (3 * m.faces.len() as i64 / 2) + m.faces.len() as i64, 2);
}

#[test]
fn malformed_obj_errors_name_file_and_line() {
    let d = common::temp_dir("badobj");
    let p = write(&d, "short.obj", b"v 0 0 0\nv 1 0 0\nv 0 1\nf 1 2 3\n");
    match shape::load(&p, LengthUnit::M) {
        Err(ShapeError::Parse { path, line, .. }) => assert_eq!((path, line), (p.clone(), 3)),
        other => panic!("expected a parse error, got {other:?}"),
    }
    let msg = shape::load(&p, LengthUnit::M).unwrap_err().to_string();
    assert!(msg.contains("short.obj:3"), "{msg}");
    let p = write(&d, "index.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n# comment\nf 1 2 9\n");
    assert!(matches!(shape::load(&p, LengthUnit::M), Err(ShapeError::BadIndex { line: 5, index: 9, .. })));
    let p = write(&d, "word.obj", b"v 0 0 zero\n");
    assert!(shape::load(&p, LengthUnit::M).unwrap_err().to_string().contains("word.obj:1: bad vertex coordinate 'zero'"));
    let p = write(&d, "empty.obj", b"# nothing\n");
    assert!(matches!(shape::load(&p, LengthUnit::M), Err(ShapeError::Invalid { .. })));
    let p = write(&d, "bin.obj", &[0xff, 0xfe, 0x00, 0x10]);
    assert!(matches!(shape::load(&p, LengthUnit::M), Err(ShapeError::Parse { .. })));
    let p = write(&d, "flat.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 3 2\n");
    assert!(shape::load(&p, LengthUnit::M).unwrap_err().to_string().contains("zero volume"));
    assert!(matches!(shape::load(&d.join("missing.obj"), LengthUnit::M), Err(ShapeError::Io { .. })));
    assert!(matches!(shape::load(&write(&d, "x.stl", b"solid"), LengthUnit::M), Err(ShapeError::UnsupportedFormat { .. })));
}

/// A unit cube (edge 1 in file units) as OBJ quads, wound clockwise on purpose, with
/// `v/vt/vn` and negative indices.
const CUBE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nvt 0 0\nvn 0 0 1\n\
f 1/1/1 2/1/1 3/1/1 4/1/1\nf 8 7 6 5\nf 1 5 6 2\nf 2 6 7 3\nf 3 7 8 4\nf -4 -8 -5 -1\n";

#[test]
fn obj_polygons_units_and_winding() {
    let d = common::temp_dir("cube");
    let p = write(&d, "cube.obj", CUBE_OBJ.as_bytes());
    let km = shape::load(&p, LengthUnit::Auto).unwrap();
    assert_eq!(km.faces.len(), 12);
    assert!((km.volume_m3() - 1e9).abs() < 1e-3, "a 1 km cube is 1e9 m^3, got {}", km.volume_m3());
    assert!(km.notes.iter().any(|n| n.contains("flipped")), "{:?}", km.notes);
    assert!((km.area_m2() - 6e6).abs() < 1e-3);
    let c = km.centroid_m();
    assert!((c - nalgebra::Vector3::repeat(500.0)).norm() < 1e-9);
    let m = shape::load(&p, LengthUnit::M).unwrap();
    assert!((m.volume_m3() - 1.0).abs() < 1e-12);
    // A model in metres (extent >= 100) stays in metres under Auto.
    let big = CUBE_OBJ.lines().map(|l| if l.starts_with("v ") { l.replace('1', "500") } else { l.to_string() }).collect::<Vec<_>>().join("\n");
    let p = write(&d, "big.obj", big.as_bytes());
    assert!((shape::load(&p, LengthUnit::Auto).unwrap().volume_m3() - 1.25e8).abs() < 1e-3);
}

fn ply_header(format: &str, nv: usize, nf: usize) -> String {
    format!(
        "ply\nformat {format} 1.0\ncomment test\nelement vertex {nv}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\n\
element face {nf}\nproperty list uchar int vertex_indices\nelement extra 1\nproperty double w\nend_header\n"
    )
}

#[test]
fn ply_ascii_and_binary_agree() {
    let d = common::temp_dir("ply");
    let cube = shape::load(&write(&d, "c.obj", CUBE_OBJ.as_bytes()), LengthUnit::M).unwrap();
    let (nv, nf) = (cube.vertices.len(), cube.faces.len());
    let mut ascii = ply_header("ascii", nv, nf);
    for v in &cube.vertices {
        ascii += &format!("{} {} {} 7\n", v.x, v.y, v.z);
    }
    for f in &cube.faces {
        ascii += &format!("3 {} {} {}\n", f[0], f[1], f[2]);
    }
    ascii += "1.5\n";
    let mut le = ply_header("binary_little_endian", nv, nf).into_bytes();
    let mut be = ply_header("binary_big_endian", nv, nf).into_bytes();
    for v in &cube.vertices {
        for c in [v.x as f32, v.y as f32, v.z as f32] {
            le.extend(c.to_le_bytes());
            be.extend(c.to_be_bytes());
        }
        le.push(7);
        be.push(7);
    }
    for f in &cube.faces {
        le.push(3);
        be.push(3);
        for &i in f {
            le.extend((i as i32).to_le_bytes());
            be.extend((i as i32).to_be_bytes());
        }
    }
    le.extend(1.5f64.to_le_bytes());
    be.extend(1.5f64.to_be_bytes());
    for (name, bytes) in [("a.ply", ascii.into_bytes()), ("le.ply", le.clone()), ("be.ply", be)] {
        let m = shape::load(&write(&d, name, &bytes), LengthUnit::M).unwrap();
        assert_eq!(m.faces, cube.faces, "{name}");
        assert!((m.volume_m3() - 1.0).abs() < 1e-9, "{name}");
    }
    // Truncated binary data is an error naming the element, not a panic.
    let cut = &le[..le.len() - 20];
    let err = shape::load(&write(&d, "cut.ply", cut), LengthUnit::M).unwrap_err().to_string();
    assert!(err.contains("cut.ply") && err.contains("'face'"), "{err}");
    let err = shape::load(&write(&d, "nohdr.ply", b"ply\nformat ascii 1.0\nelement vertex 1\n"), LengthUnit::M).unwrap_err().to_string();
    assert!(err.contains("end_header"), "{err}");
}

#[test]
fn procedural_asteroid_is_seeded_closed_and_bennu_sized() {
    let spec = procedural::ProceduralSpec { subdivisions: 4, ..Default::default() };
    let a = procedural::generate(&spec).unwrap();
    let b = procedural::generate(&spec).unwrap();
    assert_eq!(a.vertices, b.vertices);
    assert_closed(&a);
    let km3 = a.volume_m3() * 1e-9;
    assert!(km3 > 0.04 && km3 < 0.09, "{km3}");
    let c = procedural::generate(&procedural::ProceduralSpec { seed: 7, ..spec.clone() }).unwrap();
    assert_ne!(a.vertices, c.vertices);
    assert!(procedural::generate(&procedural::ProceduralSpec { equatorial_radius_m: -1.0, ..spec }).is_err());
}

#[test]
fn sphere_normals_volume_and_bounds() {
    let s = common::sphere(100.0, 5);
    let vol = s.volume_m3();
    let exact = 4.0 / 3.0 * std::f64::consts::PI * 1e6;
    assert!((vol / exact - 1.0).abs() < 2e-3, "{vol} vs {exact}");
    for (v, n) in s.vertices.iter().zip(s.vertex_normals()) {
        // Area weighting on an irregular icosphere tilts normals by up to ~0.2 deg.
        assert!((n - v.normalize()).norm() < 5e-3, "normal {n:?} at {v:?}");
    }
    let (c, r) = s.bounding_sphere();
    assert!(c.norm() < 1e-6 && (r - 100.0).abs() < 1e-6);
    // Writing and reading back gives the same mesh.
    let d = common::temp_dir("sphere");
    shape::write_obj(&s, &d.join("s.obj"), LengthUnit::Km).unwrap();
    let t = shape::load(&d.join("s.obj"), LengthUnit::Km).unwrap();
    assert_eq!(t.faces, s.faces);
    assert!((t.volume_m3() - vol).abs() / vol < 1e-6);
}

#[test]
fn a_cut_or_miswound_mesh_is_flagged_and_a_closed_one_is_not() {
    let s = common::sphere(100.0, 3);
    assert!(s.topology().closed(), "{:?}", s.topology());
    // A cut file: the last quarter of the faces missing leaves a hole rimmed by open edges.
    let mut cut = s.clone();
    cut.faces.truncate(s.faces.len() * 3 / 4);
    let t = cut.topology();
    assert!(t.open_edges > 0 && t.repeated_edges == 0, "{t:?}");
    // One face wound the other way: its 3 edges repeat its neighbours' and 3 lose their reverse.
    let mut flipped = s.clone();
    flipped.faces[0].swap(1, 2);
    assert_eq!(flipped.topology(), Topology { open_edges: 6, repeated_edges: 6 });
    // The loader says so when it reads such a file.
    let d = common::temp_dir("cut-mesh");
    shape::write_obj(&cut, &d.join("cut.obj"), LengthUnit::M).unwrap();
    let m = shape::load(&d.join("cut.obj"), LengthUnit::M).unwrap();
    assert!(m.notes.iter().any(|n| n.contains("not a closed")), "{:?}", m.notes);
    let m = shape::load(
        &{
            shape::write_obj(&s, &d.join("s.obj"), LengthUnit::M).unwrap();
            d.join("s.obj")
        },
        LengthUnit::M,
    )
    .unwrap();
    assert!(!m.notes.iter().any(|n| n.contains("not a closed")), "{:?}", m.notes);
}

#[test]
fn a_ply_header_that_declares_more_than_its_data_is_refused_at_once() {
    let d = common::temp_dir("ply-count");
    // 10^18 entries without properties: once a loop over the count (a hang).
    let p = d.join("huge.ply");
    std::fs::write(&p, "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement junk 1000000000000000000\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap();
    let e = shape::load(&p, LengthUnit::M).unwrap_err().to_string();
    assert!(e.contains("junk") && e.contains("no properties"), "{e}");
    // More entries than the data can hold.
    std::fs::write(&p, "ply\nformat binary_little_endian 1.0\nelement vertex 99999999999\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0").unwrap();
    let e = shape::load(&p, LengthUnit::M).unwrap_err().to_string();
    assert!(e.contains("more than the 4 bytes"), "{e}");
}
