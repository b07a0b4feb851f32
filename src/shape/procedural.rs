//! The embedded procedural asteroid: a seeded, Bennu-sized spinning top with craters
//! and boulders, so the program and its tests run without any data file.

use super::{Mesh, ShapeError};
use crate::rng::SplitMix64;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// Parameters of the procedural asteroid (config key `[procedural]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProceduralSpec {
    pub seed: u64,
    /// Icosphere subdivision level: faces = 20 * 4^level (6 gives 81,920).
    pub subdivisions: u32,
    /// Equatorial radius (m).
    pub equatorial_radius_m: f64,
    /// Fractional flattening towards the poles (top shape).
    pub polar_flattening: f64,
    /// Broad lumps (count, amplitude m).
    pub lumps: u32,
    pub lump_amplitude_m: f64,
    pub craters: u32,
    pub crater_radius_m: [f64; 2],
    pub boulders: u32,
    pub boulder_radius_m: [f64; 2],
}

impl Default for ProceduralSpec {
    fn default() -> Self {
        ProceduralSpec {
            seed: 101955,
            subdivisions: 6,
            equatorial_radius_m: 262.0,
            polar_flattening: 0.10,
            lumps: 14,
            lump_amplitude_m: 9.0,
            craters: 24,
            crater_radius_m: [12.0, 70.0],
            boulders: 420,
            boulder_radius_m: [3.0, 16.0],
        }
    }
}

struct Feature {
    centre: Vector3<f64>,
    /// Angular radius (rad).
    radius: f64,
    height: f64,
}

/// Generates the mesh. Deterministic for a given spec.
pub fn generate(spec: &ProceduralSpec) -> Result<Mesh, ShapeError> {
    let bad = |message: String| ShapeError::Invalid { path: "<procedural>".into(), message };
    if !(spec.equatorial_radius_m.is_finite() && spec.equatorial_radius_m > 0.0) {
        return Err(bad(format!("equatorial_radius_m must be positive, got {}", spec.equatorial_radius_m)));
    }
    if !(0.0..0.9).contains(&spec.polar_flattening) {
        return Err(bad(format!("polar_flattening must be in [0, 0.9), got {}", spec.polar_flattening)));
    }
    for (k, r) in [("crater_radius_m", spec.crater_radius_m), ("boulder_radius_m", spec.boulder_radius_m)] {
        if !(r[0] > 0.0 && r[1] >= r[0]) {
            return Err(bad(format!("{k} must be [min, max] with 0 < min <= max, got {r:?}")));
        }
    }
    let (dirs, faces) = icosphere(spec.subdivisions.min(8));
    let mut rng = SplitMix64::new(spec.seed);
    let r_eq = spec.equatorial_radius_m;
    let mut feat = |n: u32, rad: [f64; 2], h: &dyn Fn(&mut SplitMix64, f64) -> f64| -> Vec<Feature> {
        (0..n)
            .map(|_| {
                let c = rng.unit_vector();
                let r = rng.range(rad[0], rad[1]);
                let height = h(&mut rng, r);
                Feature { centre: Vector3::new(c[0], c[1], c[2]), radius: r / r_eq, height }
            })
            .collect()
    };
    let amp = spec.lump_amplitude_m;
    let lumps = feat(spec.lumps, [60.0, 180.0], &|g, _| g.range(-amp, amp));
    let craters = feat(spec.craters, spec.crater_radius_m, &|g, r| g.range(0.06, 0.14) * r);
    let boulders = feat(spec.boulders, spec.boulder_radius_m, &|g, r| r * g.range(0.25, 0.6));
    // Per boulder: a tangent direction and an aspect ratio.
    let shapes: Vec<(Vector3<f64>, f64)> = boulders
        .iter()
        .map(|f| {
            let helper = if f.centre.z.abs() < 0.9 { Vector3::z() } else { Vector3::x() };
            let t0 = f.centre.cross(&helper).normalize();
            let t1 = f.centre.cross(&t0);
            let a = rng.range(0.0, std::f64::consts::PI);
            (t0 * a.cos() + t1 * a.sin(), rng.range(1.0, 2.2))
        })
        .collect();
    let vertices = dirs
        .iter()
        .map(|d| {
            let sin_lat = d.z.abs();
            let mut r = r_eq * (1.0 - spec.polar_flattening * sin_lat.powf(1.5));
            for f in &lumps {
                let a = d.dot(&f.centre).clamp(-1.0, 1.0).acos() / f.radius;
                r += f.height * (-a * a).exp();
            }
            for f in &craters {
                let cosd = d.dot(&f.centre);
                if cosd < (1.6 * f.radius).min(3.0).cos() {
                    continue;
                }
                let x = cosd.clamp(-1.0, 1.0).acos() / f.radius;
                // Bowl with a raised rim (rim height ~ 1/4 of the depth).
                let bowl = if x < 1.0 { -f.height * (1.0 - x * x) } else { 0.0 };
                let rim = 0.15 * f.height * (-((x - 1.0) / 0.22).powi(2)).exp();
                r += bowl + rim;
            }
            for (f, (t, k)) in boulders.iter().zip(&shapes) {
                let cosd = d.dot(&f.centre);
                if cosd < (1.5 * f.radius).min(3.0).cos() {
                    continue;
                }
                // Elongated, steep-sided block: elliptical footprint of aspect k along t.
                let off = d - f.centre * cosd;
                let u1 = off.dot(t) / k;
                let u2 = off.dot(&f.centre.cross(t));
                let x = (u1 * u1 + u2 * u2).sqrt() / f.radius;
                if x < 1.0 {
                    r += f.height * (3.0 * (1.0 - x)).min(1.0);
                }
            }
            d * r
        })
        .collect();
    let mut mesh = Mesh::from_parts("procedural", vertices, faces, Path::new("<procedural>"))?;
    mesh.notes.push(format!("procedural asteroid, seed {}, {} subdivisions", spec.seed, spec.subdivisions));
    Ok(mesh)
}

/// Unit icosphere: vertex directions and outward-wound faces.
fn icosphere(level: u32) -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<Vector3<f64>> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|p| Vector3::new(p[0], p[1], p[2]).normalize())
    .collect();
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..level {
        let mut cache: HashMap<(u32, u32), u32> = HashMap::new();
        let mut mid = |a: u32, b: u32, v: &mut Vec<Vector3<f64>>| -> u32 {
            let key = if a < b { (a, b) } else { (b, a) };
            *cache.entry(key).or_insert_with(|| {
                v.push(((v[a as usize] + v[b as usize]) * 0.5).normalize());
                (v.len() - 1) as u32
            })
        };
        let mut nf = Vec::with_capacity(f.len() * 4);
        for &[a, b, c] in &f {
            let ab = mid(a, b, &mut v);
            let bc = mid(b, c, &mut v);
            let ca = mid(c, a, &mut v);
            nf.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = nf;
    }
    (v, f)
}
