//! Triangle shape models of small bodies: loading (Wavefront OBJ, PLY), derived
//! properties (normals, volume, centroid, bounding sphere) and the embedded
//! procedural asteroid.
//!
//! Inside the project every mesh is in metres in the body frame B; files in km are
//! converted on load.

mod obj;
mod ply;
pub mod procedural;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use thiserror::Error;

/// Errors of the shape module. Every variant names the file it is about.
#[derive(Debug, Error)]
pub enum ShapeError {
    #[error("cannot read shape model {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: {message}")]
    Parse { path: PathBuf, line: usize, message: String },
    #[error("{path}:{line}: face refers to vertex {index} but the file defines {count} vertices so far (indices are 1-based in OBJ, 0-based in PLY)")]
    BadIndex { path: PathBuf, line: usize, index: i64, count: usize },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: unsupported shape format (extension '{ext}'); use .obj or .ply")]
    UnsupportedFormat { path: PathBuf, ext: String },
    #[error("unknown length unit '{0}': use km, m or auto")]
    UnknownUnit(String),
}

/// Length unit of the coordinates in a shape file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LengthUnit {
    Km,
    M,
    /// Kilometres when the largest bounding-box extent is under 100 (every small-body
    /// model in km is; a Bennu model in metres is about 565), metres otherwise.
    #[default]
    Auto,
}

impl FromStr for LengthUnit {
    type Err = ShapeError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "km" => Ok(LengthUnit::Km),
            "m" => Ok(LengthUnit::M),
            "auto" => Ok(LengthUnit::Auto),
            _ => Err(ShapeError::UnknownUnit(s.to_string())),
        }
    }
}

/// Largest bounding-box extent (file units) below which `Auto` means km.
pub const AUTO_KM_EXTENT_LIMIT: f64 = 100.0;

/// A closed (or nearly closed) triangle mesh in metres, body frame.
#[derive(Debug, Clone)]
pub struct Mesh {
    pub name: String,
    pub vertices: Vec<Vector3<f64>>,
    /// Counter-clockwise seen from outside (outward normals).
    pub faces: Vec<[u32; 3]>,
    /// What the loader did that a user may want to know (dropped vertices, flips).
    pub notes: Vec<String>,
}

/// What `Mesh::topology` counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Topology {
    /// Directed edges whose reverse no face uses.
    pub open_edges: usize,
    /// Directed edges used by more than one face.
    pub repeated_edges: usize,
}

impl Topology {
    pub fn closed(&self) -> bool {
        self.open_edges == 0 && self.repeated_edges == 0
    }
}

/// Summary numbers of a mesh.
#[derive(Debug, Clone, Serialize)]
pub struct MeshStats {
    pub name: String,
    pub vertices: usize,
    pub faces: usize,
    pub volume_m3: f64,
    pub area_m2: f64,
    pub centroid_m: [f64; 3],
    pub bounding_centre_m: [f64; 3],
    pub bounding_radius_m: f64,
    pub extent_m: [f64; 3],
    pub mean_edge_m: f64,
}

impl Mesh {
    /// Builds a mesh from raw arrays: checks indices, drops unreferenced vertices
    /// (PDS ICQ files carry seam duplicates no face uses), drops degenerate faces and
    /// orients the faces outward (positive volume).
    pub fn from_parts(name: &str, vertices: Vec<Vector3<f64>>, faces: Vec<[u32; 3]>, path: &Path) -> Result<Mesh, ShapeError> {
        let invalid = |message: String| ShapeError::Invalid { path: path.to_path_buf(), message };
        if vertices.is_empty() {
            return Err(invalid("no vertices".into()));
        }
        if faces.is_empty() {
            return Err(invalid("no faces".into()));
        }
        if let Some(v) = vertices.iter().find(|v| !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite())) {
            return Err(invalid(format!("vertex with a non-finite coordinate {:?}", [v.x, v.y, v.z])));
        }
        let mut notes = Vec::new();
        let n = vertices.len();
        if let Some(f) = faces.iter().find(|f| f.iter().any(|&i| i as usize >= n)) {
            return Err(invalid(format!("face {:?} refers to a vertex beyond the {} defined", f, n)));
        }
        let before = faces.len();
        let faces: Vec<[u32; 3]> = faces.into_iter().filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2]).collect();
        if faces.len() < before {
            notes.push(format!("dropped {} faces with a repeated vertex", before - faces.len()));
        }
        // Compact away unreferenced vertices, keeping the original order.
        let mut remap = vec![u32::MAX; n];
        for f in &faces {
            for &i in f {
                remap[i as usize] = 0;
            }
        }
        let mut kept = Vec::with_capacity(n);
        for (i, r) in remap.iter_mut().enumerate() {
            if *r == 0 {
                *r = kept.len() as u32;
                kept.push(vertices[i]);
            }
        }
        if kept.len() < n {
            notes.push(format!("dropped {} unreferenced vertices", n - kept.len()));
        }
        let mut faces: Vec<[u32; 3]> = faces.iter().map(|f| [remap[f[0] as usize], remap[f[1] as usize], remap[f[2] as usize]]).collect();
        let mut mesh = Mesh { name: name.to_string(), vertices: kept, faces: Vec::new(), notes };
        mesh.faces = std::mem::take(&mut faces);
        let vol = mesh.volume_m3();
        if vol < 0.0 {
            for f in &mut mesh.faces {
                f.swap(1, 2);
            }
            mesh.notes.push("faces were wound clockwise (negative volume); flipped to outward normals".into());
        } else if vol == 0.0 {
            return Err(invalid("the mesh encloses zero volume; a shape model must be a closed surface".into()));
        }
        Ok(mesh)
    }

    /// Triangle corner positions of face `i`.
    pub fn corners(&self, i: usize) -> [Vector3<f64>; 3] {
        let f = self.faces[i];
        [self.vertices[f[0] as usize], self.vertices[f[1] as usize], self.vertices[f[2] as usize]]
    }

    /// Enclosed volume (m^3) by the divergence theorem.
    pub fn volume_m3(&self) -> f64 {
        (0..self.faces.len())
            .map(|i| {
                let [a, b, c] = self.corners(i);
                a.dot(&b.cross(&c))
            })
            .sum::<f64>()
            / 6.0
    }

    /// Volume centroid (m), assuming uniform density.
    pub fn centroid_m(&self) -> Vector3<f64> {
        let mut acc = Vector3::zeros();
        let mut vol = 0.0;
        for i in 0..self.faces.len() {
            let [a, b, c] = self.corners(i);
            let v = a.dot(&b.cross(&c)) / 6.0;
            acc += v * (a + b + c) / 4.0;
            vol += v;
        }
        acc / vol
    }

    /// Surface area (m^2).
    pub fn area_m2(&self) -> f64 {
        (0..self.faces.len())
            .map(|i| {
                let [a, b, c] = self.corners(i);
                0.5 * (b - a).cross(&(c - a)).norm()
            })
            .sum()
    }

    /// Unit outward normal of every face (zero for a degenerate face).
    pub fn facet_normals(&self) -> Vec<Vector3<f64>> {
        (0..self.faces.len())
            .map(|i| {
                let [a, b, c] = self.corners(i);
                (b - a).cross(&(c - a)).try_normalize(0.0).unwrap_or_else(Vector3::zeros)
            })
            .collect()
    }

    /// Area-weighted unit vertex normals.
    pub fn vertex_normals(&self) -> Vec<Vector3<f64>> {
        let mut acc = vec![Vector3::zeros(); self.vertices.len()];
        for (i, f) in self.faces.iter().enumerate() {
            let [a, b, c] = self.corners(i);
            let n = (b - a).cross(&(c - a));
            for &k in f {
                acc[k as usize] += n;
            }
        }
        acc.into_iter().map(|n| n.try_normalize(0.0).unwrap_or_else(Vector3::z)).collect()
    }

    /// Axis-aligned bounding box (min, max).
    pub fn bounds(&self) -> (Vector3<f64>, Vector3<f64>) {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for v in &self.vertices {
            lo = lo.inf(v);
            hi = hi.sup(v);
        }
        (lo, hi)
    }

    /// A sphere containing every vertex: centred on the bounding box, radius to the
    /// farthest vertex.
    pub fn bounding_sphere(&self) -> (Vector3<f64>, f64) {
        let (lo, hi) = self.bounds();
        let c = 0.5 * (lo + hi);
        let r = self.vertices.iter().map(|v| (v - c).norm()).fold(0.0, f64::max);
        (c, r)
    }

    /// Largest distance of a vertex from the body origin.
    pub fn max_radius_m(&self) -> f64 {
        self.vertices.iter().map(|v| v.norm()).fold(0.0, f64::max)
    }

    /// Mean distance of the vertices from the body origin.
    pub fn mean_radius_m(&self) -> f64 {
        self.vertices.iter().map(|v| v.norm()).sum::<f64>() / self.vertices.len().max(1) as f64
    }

    pub fn mean_edge_m(&self) -> f64 {
        let mut s = 0.0;
        for i in 0..self.faces.len() {
            let [a, b, c] = self.corners(i);
            s += (b - a).norm() + (c - b).norm() + (a - c).norm();
        }
        s / (3.0 * self.faces.len() as f64)
    }

    pub fn stats(&self) -> MeshStats {
        let (lo, hi) = self.bounds();
        let (bc, br) = self.bounding_sphere();
        let c = self.centroid_m();
        MeshStats {
            name: self.name.clone(),
            vertices: self.vertices.len(),
            faces: self.faces.len(),
            volume_m3: self.volume_m3(),
            area_m2: self.area_m2(),
            centroid_m: [c.x, c.y, c.z],
            bounding_centre_m: [bc.x, bc.y, bc.z],
            bounding_radius_m: br,
            extent_m: [hi.x - lo.x, hi.y - lo.y, hi.z - lo.z],
            mean_edge_m: self.mean_edge_m(),
        }
    }

    /// Edge topology: a closed, consistently wound surface uses each directed edge once
    /// and its reverse once. Counts the directed edges without a reverse (holes: a cut
    /// or damaged file) and those used more than once (faces wound against their
    /// neighbours, or non-manifold edges).
    pub fn topology(&self) -> Topology {
        let mut edges: Vec<(u32, u32)> = self.faces.iter().flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])]).collect();
        edges.sort_unstable();
        let mut t = Topology::default();
        let mut i = 0;
        while i < edges.len() {
            let mut j = i + 1;
            while j < edges.len() && edges[j] == edges[i] {
                j += 1;
            }
            if j - i > 1 {
                t.repeated_edges += j - i;
            }
            let (a, b) = edges[i];
            if edges.binary_search(&(b, a)).is_err() {
                t.open_edges += j - i;
            }
            i = j;
        }
        t
    }

    /// Scales all coordinates (unit conversion).
    fn scale(&mut self, k: f64) {
        for v in &mut self.vertices {
            *v *= k;
        }
    }
}

/// Loads an OBJ or PLY shape model and converts it to metres.
pub fn load(path: &Path, unit: LengthUnit) -> Result<Mesh, ShapeError> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let bytes = std::fs::read(path).map_err(|source| ShapeError::Io { path: path.to_path_buf(), source })?;
    let (vertices, faces) = match ext.as_str() {
        "obj" => obj::parse(&bytes, path)?,
        "ply" => ply::parse(&bytes, path)?,
        _ => return Err(ShapeError::UnsupportedFormat { path: path.to_path_buf(), ext }),
    };
    let name = path.file_stem().and_then(|s| s.to_str()).unwrap_or("shape").to_string();
    let mut mesh = Mesh::from_parts(&name, vertices, faces, path)?;
    let k = match unit {
        LengthUnit::Km => 1000.0,
        LengthUnit::M => 1.0,
        LengthUnit::Auto => {
            let (lo, hi) = mesh.bounds();
            let extent = (hi - lo).max();
            if extent < AUTO_KM_EXTENT_LIMIT {
                mesh.notes.push(format!("largest extent {extent:.4} < {AUTO_KM_EXTENT_LIMIT}: read as km"));
                1000.0
            } else {
                mesh.notes.push(format!("largest extent {extent:.1} >= {AUTO_KM_EXTENT_LIMIT}: read as m"));
                1.0
            }
        }
    };
    mesh.scale(k);
    let t = mesh.topology();
    if !t.closed() {
        mesh.notes.push(format!(
            "WARNING: not a closed, consistently wound surface ({} of {} directed edges open, {} repeated): a cut or damaged file? Volume and shadows are then unreliable",
            t.open_edges,
            3 * mesh.faces.len(),
            t.repeated_edges
        ));
    }
    Ok(mesh)
}

/// Writes a mesh as Wavefront OBJ (km or m), e.g. to export the procedural asteroid.
pub fn write_obj(mesh: &Mesh, path: &Path, unit: LengthUnit) -> Result<(), ShapeError> {
    use std::fmt::Write as _;
    let k = if unit == LengthUnit::Km { 1e-3 } else { 1.0 };
    let mut s = String::with_capacity(mesh.vertices.len() * 40 + mesh.faces.len() * 24);
    let _ = writeln!(s, "# {} written by bennunet ({})", mesh.name, if k == 1.0 { "m" } else { "km" });
    for v in &mesh.vertices {
        let _ = writeln!(s, "v {:.9} {:.9} {:.9}", v.x * k, v.y * k, v.z * k);
    }
    for f in &mesh.faces {
        let _ = writeln!(s, "f {} {} {}", f[0] + 1, f[1] + 1, f[2] + 1);
    }
    std::fs::write(path, s).map_err(|source| ShapeError::Io { path: path.to_path_buf(), source })
}
