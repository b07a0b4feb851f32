//! Renderer throughput: images per second over random views, all threads of a pool.

use crate::attitude::{self, Pointing};
use crate::camera::Camera;
use crate::geometry::LatLon;
use crate::render::{RenderError, RenderSettings, Renderer, View};
use crate::rng::SplitMix64;
use crate::scene::SceneAssets;
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// A seeded random nadir view at a range in `range_m` (from the body's centre), Sun anywhere on the
/// day side of the camera's hemisphere (phase below 90 deg), random roll.
pub fn random_view(camera: &Camera, range_m: [f64; 2], seed: u64, index: u64) -> View {
    let mut rng = SplitMix64::stream(seed, index);
    let d = rng.unit_vector();
    let ll = LatLon::of(&Vector3::new(d[0], d[1], d[2])).unwrap_or(LatLon { lat_deg: 0.0, lon_deg: 0.0 });
    let r = ll.at_range(rng.range(range_m[0], range_m[1]));
    let dir = r.normalize();
    let sun = loop {
        let s = rng.unit_vector();
        let s = Vector3::new(s[0], s[1], s[2]);
        if s.dot(&dir) > 0.0 {
            break s;
        }
    };
    let pointing = Pointing { roll_deg: rng.range(0.0, 360.0), shift_px: [0.0, 0.0] };
    let att = attitude::attitude(&r, &pointing, camera).unwrap_or_else(|_| nalgebra::Rotation3::identity());
    View { camera: *camera, position_b: r, attitude_bc: att, sun_b: sun, brightness: 1.0 }
}

#[derive(Debug, Clone, Serialize)]
pub struct ThroughputReport {
    pub shape: String,
    pub faces: usize,
    pub size: u32,
    pub fov_deg: f64,
    pub threads: usize,
    pub images: usize,
    pub seconds: f64,
    pub images_per_s: f64,
    pub mean_lit_fraction: f64,
}

/// Renders `count` random views on the current rayon pool and times them.
pub fn measure(
    assets: &SceneAssets,
    settings: &RenderSettings,
    camera: &Camera,
    range_m: [f64; 2],
    count: usize,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<ThroughputReport, RenderError> {
    let scene = assets.scene();
    let t0 = Instant::now();
    let lit: Result<Vec<f64>, RenderError> = (0..count)
        .into_par_iter()
        .map_init(Renderer::new, |r, i| {
            let v = random_view(camera, range_m, 7, i as u64);
            let out = r.render(&scene, &v, settings).map(|o| o.meta.lit_fraction);
            progress(1);
            out
        })
        .collect();
    let lit = lit?;
    let seconds = t0.elapsed().as_secs_f64();
    Ok(ThroughputReport {
        shape: assets.model.name.clone(),
        faces: assets.model.face_count(),
        size: camera.width,
        fov_deg: camera.fov_deg(),
        threads: rayon::current_num_threads(),
        images: count,
        seconds,
        images_per_s: count as f64 / seconds,
        mean_lit_fraction: lit.iter().sum::<f64>() / count.max(1) as f64,
    })
}
