//! Data sets for the networks: the paper's global sets, the 32 regional sets and the
//! sequence sets, rendered from a spec (`config/datasets/*.toml`) and a seed.
//!
//! A set is a directory `<out>/<name>/` with `images/*.png`, `labels.csv` (one row per
//! image, docs/datasets.md) and `manifest.json` (effective spec, renderer settings, seeds,
//! tool version, counts, checksums). Work is done in chunks that are committed
//! atomically, so an interrupted run leaves a set marked incomplete that `--resume`
//! completes; each image draws from its own random stream, so the result is the same
//! bytes whatever the interruption, thread count or order.

#[cfg(feature = "ground")]
mod generate;
pub mod labels;
#[cfg(feature = "ground")]
pub mod preview;
pub mod spec;

#[cfg(feature = "ground")]
pub use generate::{CHUNK_ITEMS, GenerateOptions, GenerateReport, generate, verify};

use crate::attitude::Pointing;
use crate::augment::Eraser;
use crate::camera::Camera;
use crate::geometry::{LatLon, SectorId, wrap_lon};
use crate::rng::SplitMix64;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use spec::{DatasetSpec, SetKind};
use std::path::PathBuf;
use thiserror::Error;

/// Errors of the data-set module; each names the file or key at fault.
#[derive(Debug, Error)]
pub enum DatasetError {
    #[error("cannot access {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("data-set spec {path}: {message}")]
    Spec { path: PathBuf, message: String },
    #[error("data-set spec {path}: key '{key}': {message}")]
    Key { path: PathBuf, key: String, message: String },
    #[error("{path}:{line}: {message}")]
    Labels { path: PathBuf, line: usize, message: String },
    #[error("{path} already holds a data set made from a different spec or renderer settings; remove it or choose another --out")]
    SpecMismatch { path: PathBuf },
    #[error("{path} holds an unfinished data set; run again with --resume to complete it")]
    Unfinished { path: PathBuf },
    #[error("{path} holds no data set (no manifest.json)")]
    NotADataset { path: PathBuf },
    #[error("{path} is not complete ({chunks} chunks of its {total} images written); run the same command with --resume")]
    Incomplete { path: PathBuf, chunks: usize, total: usize },
    #[error("verification of {path} failed: {message}")]
    Verify { path: PathBuf, message: String },
    #[error("interrupted after {done} of {total} images of {path}; run again with --resume to complete it")]
    Interrupted { path: PathBuf, done: usize, total: usize },
    #[error("rendering {file}: {source}")]
    Render { file: String, source: crate::render::RenderError },
    #[error("encoding {path}: {source}")]
    Png { path: PathBuf, source: image::ImageError },
    #[error(transparent)]
    Scene(#[from] crate::scene::SceneError),
    #[error("manifest {path}: {message}")]
    Manifest { path: PathBuf, message: String },
}

/// The random geometry and effects of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub position_b: Vector3<f64>,
    pub pointing: Pointing,
    pub sun_b: Vector3<f64>,
    pub brightness: f64,
    pub noise_sigma: f64,
    pub noise_seed: u64,
    pub eraser: Eraser,
    /// Seconds since the arc's start (trajectory sets; 0 otherwise).
    pub time_s: f64,
    /// Velocity relative to the rotating body, body frame (trajectory sets; 0 otherwise).
    pub velocity_b: Vector3<f64>,
}

/// Draws a camera position: uniform over the sphere, or over the area of an extended
/// sector.
fn draw_direction(rng: &mut SplitMix64, sector: Option<SectorId>) -> LatLon {
    match sector {
        None => {
            let d = rng.unit_vector();
            LatLon::of(&Vector3::new(d[0], d[1], d[2])).unwrap_or(LatLon { lat_deg: 0.0, lon_deg: 0.0 })
        }
        Some(s) => {
            let b = s.extended_bounds();
            let (z0, z1) = (b.lat_lo_deg.to_radians().sin(), b.lat_hi_deg.to_radians().sin());
            let lat = rng.range(z0, z1).clamp(-1.0, 1.0).asin().to_degrees();
            let lon = wrap_lon(rng.range(b.lon_lo_deg, b.lon_hi_deg));
            LatLon { lat_deg: lat, lon_deg: lon }
        }
    }
}

fn draw_range(rng: &mut SplitMix64, r: Option<[f64; 2]>, default: f64) -> f64 {
    match r {
        Some([a, b]) if b > a => rng.range(a, b),
        Some([a, _]) => a,
        None => default,
    }
}

/// The spec's shift eraser for one frame (none with probability 1 - p).
fn draw_eraser(rng: &mut SplitMix64, spec: &DatasetSpec, camera: &Camera) -> Eraser {
    match &spec.augment.eraser {
        Some(e) if rng.uniform() < e.probability => Eraser::random(rng, camera.width, camera.height, e.max_fraction),
        _ => Eraser::default(),
    }
}

/// Largest shift per axis (px) for this spec's image size.
pub fn max_shift_px(spec: &DatasetSpec) -> f64 {
    spec.augment.max_shift_px_at_224 * spec.camera.size as f64 / 224.0
}

/// The first (or only) frame of item `index` of a stream.
pub fn sample_item(spec: &DatasetSpec, camera: &Camera, stream_seed: u64, index: u64) -> Sample {
    if spec.kind == SetKind::Trajectory {
        return trajectory_frame(spec, camera, stream_seed, index);
    }
    let mut rng = SplitMix64::stream(stream_seed, index);
    let ll = draw_direction(&mut rng, spec.sector_id());
    let band = spec.altitude_band();
    let r = ll.at_range(rng.range(band[0], band[1]) + spec.body_radius_m);
    let sun = draw_sun(&mut rng, &r.normalize(), spec.sun.max_phase_deg);
    let a = &spec.augment;
    let roll = draw_range(&mut rng, a.roll_deg, 0.0);
    let smax = max_shift_px(spec);
    let shift = if smax > 0.0 { [rng.range(-smax, smax), rng.range(-smax, smax)] } else { [0.0, 0.0] };
    let brightness = 1.0 + draw_range(&mut rng, a.brightness, 0.0);
    let noise_sigma = draw_range(&mut rng, a.noise_sigma, 0.0);
    let noise_seed = rng.next_u64();
    let eraser = draw_eraser(&mut rng, spec, camera);
    Sample {
        position_b: r,
        pointing: Pointing { roll_deg: wrap_lon(roll), shift_px: shift },
        sun_b: sun,
        brightness,
        noise_sigma,
        noise_seed,
        eraser,
        time_s: 0.0,
        velocity_b: Vector3::zeros(),
    }
}

/// A direction within `max_phase_deg` of `dir` (uniform on the sphere, rejected beyond).
fn draw_sun(rng: &mut SplitMix64, dir: &Vector3<f64>, max_phase_deg: f64) -> Vector3<f64> {
    let cos_max = max_phase_deg.to_radians().cos();
    for _ in 0..1000 {
        let s = rng.unit_vector();
        let s = Vector3::new(s[0], s[1], s[2]);
        if s.dot(dir) >= cos_max {
            return s;
        }
    }
    *dir
}

/// The start of the arc of one split: inertial state at t = 0, the Sun (inertial) and the
/// camera's base roll.
fn trajectory_start(spec: &DatasetSpec, stream_seed: u64) -> (crate::orbit::State, Vector3<f64>, f64) {
    let t = spec.trajectory.clone().unwrap_or_default();
    let dynamics = t.dynamics();
    // The arc's own stream (index u64::MAX: never a frame's).
    let mut rng = SplitMix64::stream(stream_seed, u64::MAX);
    let ll = draw_direction(&mut rng, None);
    let band = spec.altitude_band();
    let r = ll.at_range(rng.range(band[0], band[1]) + spec.body_radius_m);
    let dir = r.normalize();
    // A random direction across the line of sight.
    let a = rng.unit_vector();
    let across = Vector3::new(a[0], a[1], a[2]).cross(&dir).try_normalize(1e-9).unwrap_or_else(|| dir.cross(&Vector3::z()).normalize());
    let vt = draw_range(&mut rng, Some(t.tangential_speed_factor), 1.0) * dynamics.circular_speed(r.norm());
    let vr = draw_range(&mut rng, Some(t.radial_speed_mps), 0.0);
    let sun = draw_sun(&mut rng, &dir, spec.sun.max_phase_deg);
    let roll = draw_range(&mut rng, spec.augment.roll_deg, 0.0);
    (crate::orbit::State { r, v: across * vt + dir * vr }, sun, roll)
}

/// The slew shift (px) at time `t_s`: window `floor(t / interval)` holds, with the
/// spec's probability, one excursion `sin^2` out to a random shift and back.
fn slew_shift(t: &spec::TrajectorySpec, stream_seed: u64, smax: f64, t_s: f64) -> [f64; 2] {
    if t.slew_probability <= 0.0 || smax <= 0.0 {
        return [0.0, 0.0];
    }
    let w = (t_s / t.slew_interval_s).floor();
    let mut rng = SplitMix64::stream(stream_seed ^ 0x51E3_0000, w.max(0.0) as u64);
    if rng.uniform() >= t.slew_probability {
        return [0.0, 0.0];
    }
    let start = w * t.slew_interval_s + rng.uniform() * (t.slew_interval_s - t.slew_duration_s);
    let target = [rng.range(-smax, smax), rng.range(-smax, smax)];
    let tau = (t_s - start) / t.slew_duration_s;
    if !(0.0..=1.0).contains(&tau) {
        return [0.0, 0.0];
    }
    let k = (std::f64::consts::PI * tau).sin().powi(2);
    [target[0] * k, target[1] * k]
}

/// Frame `index` of a trajectory arc: the state propagated from the arc's start to
/// `index * cadence` (RK4, 60 s steps at most), seen in the rotating body frame; the
/// pointing nadir with the slew and per-frame jitter; the effects per frame as in other
/// sets. The same frame whatever the others (each is computed from the start).
fn trajectory_frame(spec: &DatasetSpec, camera: &Camera, stream_seed: u64, index: u64) -> Sample {
    let t = spec.trajectory.clone().unwrap_or_default();
    let dynamics = t.dynamics();
    let (start, sun_i, roll0) = trajectory_start(spec, stream_seed);
    let time_s = index as f64 * t.cadence_s;
    let (now, _) = dynamics.propagate(&start, time_s, 60.0);
    let body = dynamics.to_body(&now, time_s);
    let mut rng = SplitMix64::stream(stream_seed, index);
    let jitter = t.attitude_noise_deg;
    let px_per_deg = camera.f_px * 1f64.to_radians();
    let smax = t.slew_max_shift_px_at_224 * spec.camera.size as f64 / 224.0;
    let slew = slew_shift(&t, stream_seed, smax, time_s);
    let roll = roll0 + jitter * rng.normal();
    let shift = [slew[0] + jitter * px_per_deg * rng.normal(), slew[1] + jitter * px_per_deg * rng.normal()];
    let a = &spec.augment;
    let brightness = 1.0 + draw_range(&mut rng, a.brightness, 0.0);
    let noise_sigma = draw_range(&mut rng, a.noise_sigma, 0.0);
    let noise_seed = rng.next_u64();
    let eraser = draw_eraser(&mut rng, spec, camera);
    Sample {
        position_b: body.r,
        pointing: Pointing { roll_deg: wrap_lon(roll), shift_px: shift },
        sun_b: dynamics.body_from_inertial(time_s) * sun_i,
        brightness,
        noise_sigma,
        noise_seed,
        eraser,
        time_s,
        velocity_b: body.v,
    }
}

/// All frames of item `index`: one for global and regional sets; for sequences the first
/// frame as above, then Gaussian steps of latitude, longitude, altitude, roll and shift
/// (the Sun and brightness stay; noise and eraser are drawn per frame).
pub fn sample_frames(spec: &DatasetSpec, camera: &Camera, stream_seed: u64, index: u64) -> Vec<Sample> {
    let first = sample_item(spec, camera, stream_seed, index);
    if spec.kind != SetKind::Sequence {
        return vec![first];
    }
    let q = spec.sequence.clone().unwrap_or_default();
    let mut rng = SplitMix64::stream(stream_seed ^ 0x5EC0_E1CE, index);
    let band = spec.altitude_band();
    let smax = max_shift_px(spec);
    let dshift = q.dshift_px_at_224 * spec.camera.size as f64 / 224.0;
    let mut out = vec![first.clone()];
    let mut cur = first;
    for _ in 1..q.frames {
        let ll = LatLon::of(&cur.position_b).unwrap_or(LatLon { lat_deg: 0.0, lon_deg: 0.0 });
        let lat = (ll.lat_deg + q.dlat_deg * rng.normal()).clamp(-89.9, 89.9);
        let lon = wrap_lon(ll.lon_deg + q.dlon_deg * rng.normal());
        let alt = ((cur.position_b.norm() - spec.body_radius_m) * (1.0 + q.dalt_fraction * rng.normal())).clamp(band[0], band[1]);
        let roll = wrap_lon(cur.pointing.roll_deg + q.droll_deg * rng.normal());
        let mut shift = cur.pointing.shift_px;
        if smax > 0.0 {
            for s in &mut shift {
                *s = (*s + dshift * rng.normal()).clamp(-smax, smax);
            }
        }
        let noise_sigma = draw_range(&mut rng, spec.augment.noise_sigma, 0.0);
        let noise_seed = rng.next_u64();
        let eraser = draw_eraser(&mut rng, spec, camera);
        cur = Sample {
            position_b: LatLon { lat_deg: lat, lon_deg: lon }.at_range(alt + spec.body_radius_m),
            pointing: Pointing { roll_deg: roll, shift_px: shift },
            noise_sigma,
            noise_seed,
            eraser,
            ..cur
        };
        out.push(cur.clone());
    }
    out
}

/// Counts of a data set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Counts {
    pub train: usize,
    pub val: usize,
    pub test: usize,
    pub images: usize,
}

/// Whether item `i` of `n` belongs to validation: exactly round(n * f) items, spread evenly.
pub fn is_val(i: usize, val_fraction: f64) -> bool {
    ((i + 1) as f64 * val_fraction).floor() > (i as f64 * val_fraction).floor()
}

/// The contents of `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: u32,
    pub tool: String,
    /// "in-progress" until every chunk is written, then "complete".
    pub status: String,
    pub spec: DatasetSpec,
    pub render: crate::render::RenderSettings,
    pub photometry: crate::photometry::Photometry,
    /// The shape model's file and its vertex/face counts.
    pub shape: String,
    pub shape_faces: usize,
    pub seed: u64,
    pub test_seed: u64,
    pub counts: Counts,
    /// sha256 of labels.csv.
    pub labels_sha256: String,
    /// sha256 of the concatenated hex sha256 of every PNG, in labels order.
    pub images_sha256: String,
}

pub const MANIFEST_FORMAT: u32 = 1;
