//! Helpers shared by the integration tests.
#![allow(dead_code)]

use bennunet::shape::Mesh;
use bennunet::shape::procedural::{self, ProceduralSpec};
use nalgebra::Vector3;
use std::path::PathBuf;

/// A 224 px frame with a lit disc (a target for the nets) `offset` px right of centre.
pub fn lit_disc(offset: f32) -> Vec<u8> {
    (0..224 * 224)
        .map(|i| {
            let (x, y) = ((i % 224) as f32 - 112.0 - offset, (i / 224) as f32 - 100.0);
            if x * x + y * y < 3000.0 { (120.0 + 0.4 * x) as u8 } else { 0 }
        })
        .collect()
}

/// The data directory (BENNUNET_DATA or ../shared/data). Tests that need the real data
/// fail when it is missing, unless BENNUNET_SKIP_DATA_TESTS=1 says to skip them.
pub fn data_dir() -> Option<PathBuf> {
    let p = std::env::var_os("BENNUNET_DATA").map(PathBuf::from).unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    if p.join("bennu/shape").is_dir() {
        return Some(p);
    }
    if std::env::var_os("BENNUNET_SKIP_DATA_TESTS").is_some() {
        eprintln!("skipping: no data directory at {} (BENNUNET_SKIP_DATA_TESTS set)", p.display());
        return None;
    }
    panic!("data directory {} not found: set BENNUNET_DATA, or BENNUNET_SKIP_DATA_TESTS=1 to skip real-data tests", p.display());
}

/// A smooth sphere of radius `r` metres (a featureless procedural body).
pub fn sphere(r: f64, subdivisions: u32) -> Mesh {
    let spec = ProceduralSpec {
        subdivisions,
        equatorial_radius_m: r,
        polar_flattening: 0.0,
        lumps: 0,
        craters: 0,
        boulders: 0,
        ..ProceduralSpec::default()
    };
    procedural::generate(&spec).expect("sphere spec is valid")
}

/// Two meshes merged into one, the second translated by `offset`.
pub fn merge(a: &Mesh, b: &Mesh, offset: Vector3<f64>) -> Mesh {
    let mut v = a.vertices.clone();
    let n = v.len() as u32;
    v.extend(b.vertices.iter().map(|p| p + offset));
    let mut f = a.faces.clone();
    f.extend(b.faces.iter().map(|t| [t[0] + n, t[1] + n, t[2] + n]));
    Mesh::from_parts("merged", v, f, std::path::Path::new("<test>")).expect("valid merged mesh")
}

/// A temporary directory unique to the test.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bennunet-test-{}-{}", name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// A temporary copy (`temp_dir(tag)`) of the files of a bundle directory (not its
/// sub-folders), for tests that break a manifest or a model.
pub fn bundle_copy(from: &std::path::Path, tag: &str) -> PathBuf {
    let d = temp_dir(tag);
    for entry in std::fs::read_dir(from).expect("read the bundle directory") {
        let p = entry.expect("a directory entry").path();
        if p.is_file() {
            std::fs::copy(&p, d.join(p.file_name().expect("a file name"))).expect("copy a bundle file");
        }
    }
    d
}
